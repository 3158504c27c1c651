"""Garbage is not a recording, and on a live link it gives no attitude."""

from __future__ import annotations

import random
import re
from pathlib import Path

import pytest

from bench import faults
from gateway import cli
from gateway.framing import NO_FRAMES_HINT, encode_protocol1
from harness import warm
from harness.device import flight_frames


def replay_exit(tmp_path: Path, path: Path, capsys) -> tuple[int, str]:
    code = cli.main(["replay", str(path), "--speed", "0", "--out", f"tlog:{tmp_path / 'out.tlog'}", "-q"])
    return code, capsys.readouterr().err


@pytest.mark.parametrize("size, seed", [(1_000, 1), *((200_000, seed) for seed in range(6)), (4_000_000, 7)])
def test_a_replay_of_random_bytes_of_any_size_exits_1_with_the_hint(tmp_path, capsys, size, seed):
    path = tmp_path / "g.bin"
    path.write_bytes(random.Random(seed).randbytes(size))
    code, err = replay_exit(tmp_path, path, capsys)
    assert code == 1 and NO_FRAMES_HINT in err.splitlines()[-1], err


@pytest.mark.slow(seconds=6)
def test_a_real_recording_with_1_percent_of_its_bytes_replaced_replays(tmp_path, capsys):
    name, counts = faults.real_recordings(limit=1)[0]
    frames = [encode_protocol1(c, i % 256) for i, c in enumerate(counts.astype(int).tolist())]
    stream, damaged = faults.corrupt(frames, 0.01, seed=2)
    path = tmp_path / f"{name}.bin"
    path.write_bytes(stream)
    code = cli.main(["replay", str(path), "--speed", "0", "--out", f"tlog:{tmp_path / 'out.tlog'}"])
    summary = capsys.readouterr().out.splitlines()[-1]
    assert code == 0, summary
    # "PATH: N frames, ...": more than 90 % of the frames come through, so nearly 0.9 of the bytes are
    # frames, far above the MIN_FRAME_SHARE below which a replay refuses the file
    decoded = int(re.search(r": (\d+) frames,", summary).group(1))
    assert decoded > 0.9 * len(frames), summary


def test_mostly_garbage_around_real_frames_is_refused_too(tmp_path, capsys):
    _, frames = flight_frames(2.0)
    rng = random.Random(4)
    path = tmp_path / "mixed.bin"
    path.write_bytes(b"".join(f + rng.randbytes(20) for f in frames))    # 12 bytes of frame, 20 of garbage
    code, err = replay_exit(tmp_path, path, capsys)
    assert code == 1 and "% of its" in err and "bytes are frames" in err, err


def test_a_file_source_of_mostly_garbage_exits_1_with_the_hint(tmp_path):
    _, frames = flight_frames(1.0)
    rng = random.Random(8)
    path = tmp_path / "mixed.bin"
    path.write_bytes(b"".join(f + rng.randbytes(20) for f in frames))
    done = warm.run(["run", "--source", f"file:{path}", "--out", f"tlog:{tmp_path / 'x.tlog'}", "--params-file",
                     str(tmp_path / "p.yaml")], capture_output=True, text=True, timeout=60)
    assert done.returncode == 1, done.stderr
    assert NO_FRAMES_HINT in done.stderr.splitlines()[-1] and "bytes are frames" in done.stderr


def _samples(feed_chunks: list[bytes], lock: bool) -> int:
    pipeline = faults._pipeline()
    if lock:
        pipeline.lock_to_link()
    out = []
    pipeline.add_tap(lambda t, counts, sample, attitude: out.append(t))
    for chunk in feed_chunks:
        pipeline.feed(chunk)
    return len(out)


def test_a_live_link_of_random_bytes_gives_no_sample_while_recordings_need_no_lock():
    rng = random.Random(5)
    garbage = [rng.randbytes(120) for _ in range(20_000)]      # 2.4 MB in reads of 120 bytes
    assert _samples(garbage, lock=False) > 0                  # a frame now and then decodes
    assert _samples(garbage, lock=True) == 0


def test_a_live_link_goes_on_after_a_run_of_consistent_frames_and_stays_on_through_damage():
    _, frames = flight_frames(2.0)
    reads = [b"".join(frames[k:k + 4]) for k in range(0, len(frames), 4)]
    assert _samples(reads, lock=True) == len(frames)            # a clean link loses nothing to the lock
    noisy_start = [random.Random(3).randbytes(500)] + reads      # the first read's frames come after garbage
    assert len(frames) - 4 <= _samples(noisy_start, lock=True) < len(frames)
    stream, _ = faults.corrupt(frames, 0.01, seed=6)
    damaged_reads = [stream[k:k + 48] for k in range(0, len(stream), 48)]
    assert _samples(damaged_reads, lock=True) > 0.85 * len(frames)


@pytest.mark.slow(seconds=5)
def test_random_bytes_on_a_serial_port_give_heartbeats_and_no_attitude():
    result = faults.garbage_on_a_live_link(seconds=3.0)
    assert result["heartbeats"] >= 2, result["log"]
    assert result["attitude"] == 0, result["log"]
