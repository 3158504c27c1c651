"""THD+N (docs/conventions.md §5): synthetic sines with known harmonics and noise, through the library and the CLI."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from fusion.quality import thdn
from tests.calibration_sim import RATE_HZ, SimRecording
from tests.filetools import write_raw, write_report_text
from tests.support import SCIENCE_GROUP
from tests.test_calibrate import run_cli

pytestmark = SCIENCE_GROUP

VOLTS_PER_COUNT = 3.3 / 4096


def sine(freq_hz: float, seconds: float = 10.0, harmonics=((2, 0.05), (3, 0.03)), noise_v: float = 0.003,
         amplitude_v: float = 1.0, seed: int = 0) -> tuple[np.ndarray, float]:
    """A test signal around the 1.65 V mid-scale and its true THD+N (harmonic and noise power / fundamental)."""
    t = np.arange(int(seconds * RATE_HZ)) / RATE_HZ
    volts = 1.65 + amplitude_v * np.sin(2 * np.pi * freq_hz * t + 0.3)
    for order, amp in harmonics:
        volts += amp * np.sin(2 * np.pi * order * freq_hz * t + order)
    volts += np.random.default_rng(seed).normal(0.0, noise_v, len(t))
    true = (sum(a * a / 2 for _, a in harmonics) + noise_v ** 2) / (amplitude_v ** 2 / 2)
    return volts, true


@pytest.mark.parametrize("freq_hz", [25.0, 37.3, 61.7, 100.7, 172.4, 249.1])
def test_thdn_of_a_sine_with_known_harmonics_is_within_one_percent(freq_hz):
    volts, true = sine(freq_hz)
    result = thdn(volts, RATE_HZ)
    assert result.thdn == pytest.approx(true, rel=0.01)
    assert result.test_freq_hz == pytest.approx(freq_hz, abs=0.01)
    assert result.thdn_db == pytest.approx(10 * math.log10(true), abs=0.05)


def test_a_distorted_sine_like_table_6_4_at_250_hz():
    # 0.35 of the fundamental's power elsewhere, as measured at 250 Hz (docs/conventions.md §5); the
    # harmonics alias (500 Hz to 10 Hz, 750 Hz to 240 Hz, 1 kHz to 20 Hz) and still count
    volts, true = sine(250.0, harmonics=((2, 0.5), (3, 0.3), (4, 0.07)), noise_v=0.01)
    assert true == pytest.approx(0.35, abs=0.01)
    assert thdn(volts, RATE_HZ).thdn == pytest.approx(true, rel=0.01)


def test_a_short_record_widens_the_fundamental_band_to_the_windows_lobe():
    volts, true = sine(50.3, seconds=1.0, noise_v=0.0)
    result = thdn(volts, RATE_HZ)
    assert result.half_band_hz > 1.0
    assert result.thdn == pytest.approx(true, rel=0.01)


def _recording(volts: np.ndarray, channel: int) -> SimRecording:
    counts = np.full((len(volts), 6), 2048)
    counts[:, channel] = np.clip(np.rint(volts / VOLTS_PER_COUNT), 0, 4095)
    return SimRecording(np.arange(len(volts)) / RATE_HZ, counts, np.zeros(len(volts)))


@pytest.mark.slow(seconds=1)
def test_cli_measures_a_recording_and_plots_its_spectrum(tmp_path, capsys):
    volts, true = sine(100.0)
    write_raw(str(tmp_path / "100Hz.bin"), _recording(volts, 2).counts)
    assert run_cli("thdn", str(tmp_path / "100Hz.bin"), "--channel", "az", "--plot", str(tmp_path / "s.png")) == 0
    printed = capsys.readouterr().out
    assert "test frequency 100.00 Hz" in printed
    # through 12-bit counts: quantisation adds ~0.8 mV / sqrt(12) of noise, under 1 % of this THD+N
    measured = float(re.search(r"THD\+N (\S+) \((\S+) dB\)", printed).group(1))
    assert measured == pytest.approx(true, rel=0.01)
    assert (tmp_path / "s.png").stat().st_size > 0


def test_cli_sweep_prints_table_6_4_layout_in_frequency_order(tmp_path, capsys):
    sweep = tmp_path / "sweep"
    sweep.mkdir()
    expected = {}
    for name, freq in (("b.txt", 150.0), ("a.txt", 25.0), ("c.txt", 75.0)):
        volts, expected[freq] = sine(freq, seconds=4.0, harmonics=((2, 0.1),))
        recording = _recording(volts, 0)
        write_report_text(str(sweep / name), recording.t_s, recording.counts * VOLTS_PER_COUNT)
    (sweep / "notes.md").write_text("not a recording\n")
    assert run_cli("thdn", str(sweep), "--channel", "ax", "--sweep", "--plot", str(tmp_path / "sweep.png")) == 0
    captured = capsys.readouterr()
    rows = [line.split() for line in captured.out.splitlines()[1:] if line[:1].isdigit()]
    assert [float(r[0]) for r in rows] == pytest.approx([25.0, 75.0, 150.0], abs=0.01)
    assert [float(r[1]) for r in rows] == pytest.approx([expected[f] for f in (25.0, 75.0, 150.0)], abs=2e-4)
    assert "notes.md" in captured.err
    assert (tmp_path / "sweep.png").stat().st_size > 0


def test_cli_folder_without_sweep_is_a_clear_error(tmp_path, capsys):
    assert run_cli("thdn", str(tmp_path), "--channel", "ax") == 2
    assert "pass --sweep" in capsys.readouterr().err
