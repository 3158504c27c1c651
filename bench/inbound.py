"""Benchmark: the worst ATTITUDE gap while ground-station traffic floods every inbound endpoint.

Runs the live gateway on the simulated IMU with three inbound endpoints (the
udpout socket a ground station answers to, a udpin and a tcpin), watches its
ATTITUDE on the udpout link with kernel receive timestamps (SO_TIMESTAMPNS:
the watcher's own scheduling does not count), and floods each endpoint in
turn with:

- ``param-requests``: PARAM_REQUEST_LIST and PARAM_REQUEST_READ as fast as they go
- ``64k-datagrams``: 64 KB datagrams (TCP: writes) packed with PARAM_REQUEST_READ
- ``param-set-burst``: PARAM_SET at 1,000/s, then a kill -9 after the burst: every accepted value
  must be in the overrides file when the gateway starts again
- ``garbage``: random bytes
- ``wrong-mavlink``: valid MAVLink that is wrong: other targets, unknown ids, bad checksums,
  MAVLink 1, unknown parameters, unsupported commands
- ``idle-tcp``: 40 idle TCP connections, then a real client must still get telemetry

Target: every gap ≤ 100 ms. Timing on a shared machine is noisy: rerun on a quiet one.

    python bench/inbound.py                  # 3 s per flood and endpoint
    python bench/inbound.py --seconds 1 --floods garbage,idle-tcp
"""

from __future__ import annotations

import argparse
import random
import socket
import struct
import sys
import tempfile
import threading
import time
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from harness.process import Gateway, free_port

FLOODS = ("param-requests", "64k-datagrams", "param-set-burst", "garbage", "wrong-mavlink", "idle-tcp")
ENDPOINTS = ("udpout", "udpin", "tcpin")
TARGET_GAP_S = 0.100
PARAMS_FILE = "params.yaml"
# Linux's SO_TIMESTAMPNS (the ancillary message has the same number); Python does not export it
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)


class Watcher(threading.Thread):
    """The ground station on the udpout link: ATTITUDE arrival times, stamped by the kernel."""

    def __init__(self, port: int) -> None:
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.2)
        self.gateway_addr: tuple[str, int] | None = None
        self.stamps: list[float] = []       # kernel CLOCK_REALTIME of each ATTITUDE
        self.accepted: dict[str, float] = {}   # the last PARAM_VALUE of each parameter: what the gateway took
        self.accepted_at = 0.0
        self.running = True

    def run(self) -> None:
        attitude = mavlink.MAVLINK_MSG_ID_ATTITUDE
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        while self.running:
            try:
                data, anc, _flags, addr = self.sock.recvmsg(2048, 64)
            except (TimeoutError, socket.timeout):
                continue
            except OSError:
                return
            self.gateway_addr = addr
            # MAVLink 2 header: msgid in bytes 7..9; one packet per datagram from the gateway
            if len(data) > 10 and data[0] == 0xFD and data[7] | data[8] << 8 | data[9] << 16 == attitude:
                for level, kind, value in anc:
                    if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
                        sec, nsec = struct.unpack("qq", value[:16])
                        self.stamps.append(sec + nsec * 1e-9)
            elif len(data) > 10 and data[7] == mavlink.MAVLINK_MSG_ID_PARAM_VALUE and data[8] == data[9] == 0:
                for msg in parser.parse_buffer(data) or []:
                    if msg.get_type() == "PARAM_VALUE":
                        self.accepted[msg.param_id] = msg.param_value
                        self.accepted_at = time.time()

    def worst_gap_s(self, start_s: float, end_s: float) -> float:
        """The longest time between two ATTITUDE arrivals in [start, end] (wall clock)."""
        inside = [t for t in self.stamps if start_s <= t <= end_s]
        if len(inside) < 2:
            return float("inf")
        return max(b - a for a, b in zip(inside, inside[1:], strict=False))

    def stop(self) -> None:
        self.running = False
        self.sock.close()


def start_gateway(tmp: Path, watch_port: int, udpin_port: int, tcpin_port: int) -> Gateway:
    """The gateway with the three inbound endpoints; its overrides in ``tmp/params.yaml``, kept across restarts."""
    return Gateway(["--out", f"udpout:127.0.0.1:{watch_port}", "--out", f"udpin:127.0.0.1:{udpin_port}",
                    "--out", f"tcpin:127.0.0.1:{tcpin_port}", "--params-file", str(tmp / PARAMS_FILE)], tmp)


class Sender:
    """Packs MAVLink as a ground station would (sysid 250), and sends it to one endpoint."""

    def __init__(self, kind: str, address: tuple[str, int]) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=250, srcComponent=190)
        self.kind = kind
        self.address = address
        if kind == "tcpin":
            # blocking: a partial write would cut a packet, and a stream is not a radio
            self.sock = socket.create_connection(address, timeout=2)
        else:
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.sock.setblocking(False)

    def pack(self, msg: mavlink.MAVLink_message) -> bytes:
        packet = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) & 0xFF
        return packet

    def send(self, data: bytes) -> None:
        try:
            if self.kind == "tcpin":
                self.sock.sendall(data)
            else:
                self.sock.sendto(data, self.address)
        except (BlockingIOError, InterruptedError, ConnectionError, OSError):
            pass      # a full socket buffer drops, as a radio would

    def close(self) -> None:
        self.sock.close()


def _param_requests(sender: Sender, rng: random.Random) -> bytes:
    if rng.random() < 0.2:
        return sender.pack(sender.mav.param_request_list_encode(1, 1))
    return sender.pack(sender.mav.param_request_read_encode(1, 1, b"", rng.randrange(60)))


def _wrong_mavlink(sender: Sender, rng: random.Random) -> bytes:
    choice = rng.randrange(6)
    mav = sender.mav
    if choice == 0:
        return sender.pack(mav.command_long_encode(7, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
    if choice == 1:
        return sender.pack(mav.param_set_encode(1, 1, b"NO_SUCH_PARAM", 1.0, 9))
    if choice == 2:
        return sender.pack(mav.command_long_encode(1, 1, 31999, 0, float("nan"), 0, 0, 0, 0, 0, 0))
    if choice == 3:
        packet = bytearray(sender.pack(mav.param_request_read_encode(1, 1, b"SR_ATTITUDE", -1)))
        packet[-1] ^= 0xFF                                            # bad checksum
        return bytes(packet)
    if choice == 4:
        payload = bytes(rng.randrange(256) for _ in range(30))        # an id no dialect knows
        return bytes([0xFD, len(payload), 0, 0, 0, 250, 190, 0x0F, 0x27, 0]) + payload + b"\0\0"
    return msg_v1(sender)


def msg_v1(sender: Sender) -> bytes:
    """A MAVLink 1 heartbeat (fine) for a system that is not there."""
    mav1 = mavlink.MAVLink(None, srcSystem=251, srcComponent=1)
    return mav1.heartbeat_encode(6, 8, 0, 0, 0).pack(mav1, force_mavlink1=True)


def flood(kind: str, name: str, address: tuple[str, int], seconds: float, rng: random.Random,
          tmp: Path) -> dict:
    """Send ``name`` traffic to one endpoint for ``seconds``; returns what was sent."""
    sender = Sender(kind, address)
    sent = 0
    end = time.monotonic() + seconds
    try:
        if name == "idle-tcp":
            idle = []
            for _ in range(40):       # as many as the machine lets one process open (some sandboxes: ~9)
                try:
                    idle.append(socket.create_connection(address, timeout=1))
                except OSError:
                    break
            time.sleep(seconds)
            return {"sent": len(idle), "idle": idle}
        if name == "param-set-burst":
            # 1,000/s over four parameters; the last accepted value of each must survive a kill -9
            names = [b"SR_RAW_IMU", b"SR_SCALED_IMU", b"SR_HIGHRES_IMU", b"SR_SYSTEM_TIME"]
            next_s = time.monotonic()
            while time.monotonic() < end:
                pname = names[sent % 4]
                value = float(1 + sent % 20)
                sender.send(sender.pack(sender.mav.param_set_encode(1, 1, pname, value, 9)))
                sent += 1
                next_s += 0.001
                time.sleep(max(0.0, next_s - time.monotonic()))
            return {"sent": sent, "names": [n.decode() for n in names]}
        while time.monotonic() < end:
            if name == "param-requests":
                data = _param_requests(sender, rng)
            elif name == "64k-datagrams":
                one = sender.pack(sender.mav.param_request_read_encode(1, 1, b"SR_ATTITUDE", -1))
                data = one * (65000 // len(one))
            elif name == "garbage":
                data = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 600)))
            else:
                data = _wrong_mavlink(sender, rng)
            sender.send(data)
            sent += 1
            if sent % 50 == 0:
                time.sleep(0.001)     # yield the core now and then: two cores, five helpers
        return {"sent": sent}
    finally:
        sender.close()


def answered(kind: str, address: tuple[str, int], timeout_s: float = 3.0) -> float | None:
    """Seconds until a fresh ground station gets a HEARTBEAT from ``address`` (None: never)."""
    mav = mavlink.MAVLink(None, srcSystem=249, srcComponent=190)
    hello = mav.heartbeat_encode(6, 8, 0, 0, 0).pack(mav)
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    start = time.monotonic()
    if kind == "tcpin":
        sock = socket.create_connection(address, timeout=timeout_s)
    else:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.settimeout(0.2)
    try:
        while time.monotonic() - start < timeout_s:
            try:
                if kind == "tcpin":
                    sock.send(hello)
                    data = sock.recv(65536)
                else:
                    sock.sendto(hello, address)
                    data = sock.recv(65536)
            except (TimeoutError, socket.timeout):
                continue
            for msg in parser.parse_buffer(data) or []:
                if msg.get_type() == "HEARTBEAT" and msg.get_srcSystem() == 1:
                    return time.monotonic() - start
        return None
    finally:
        sock.close()


def run(seconds: float, floods: list[str], endpoints: list[str]) -> list[dict]:
    """Each flood at each endpoint against one gateway."""
    rng = random.Random(10)
    results = []
    with tempfile.TemporaryDirectory(prefix="imu-inbound-") as tmpdir:
        tmp = Path(tmpdir)
        watch, udpin, tcpin = free_port(), free_port(), free_port(socket.SOCK_STREAM)
        watcher = Watcher(watch)
        watcher.start()
        gateway = start_gateway(tmp, watch, udpin, tcpin)
        try:
            deadline = time.monotonic() + 15
            while watcher.gateway_addr is None or len(watcher.stamps) < 50:
                if time.monotonic() > deadline:
                    raise SystemExit("the gateway sent no ATTITUDE within 15 s")
                time.sleep(0.1)
            for name in floods:
                for kind in endpoints:
                    if name == "idle-tcp" and kind != "tcpin":
                        continue
                    if name == "64k-datagrams" and kind == "tcpin":
                        pass      # 64 KB writes on the stream: the same bytes, in TCP's pieces
                    address = {"udpout": watcher.gateway_addr, "udpin": ("127.0.0.1", udpin),
                               "tcpin": ("127.0.0.1", tcpin)}[kind]
                    assert address is not None
                    start_s = time.time()
                    info = flood(kind, name, address, seconds, rng, tmp)
                    end_s = time.time()
                    result = {"flood": name, "endpoint": kind, "sent": info["sent"],
                              "gap_ms": 1000 * watcher.worst_gap_s(start_s, end_s)}
                    if name == "idle-tcp":
                        result["newcomer_s"] = answered(kind, address)
                        for sock in info["idle"]:
                            sock.close()
                    if name == "param-set-burst":
                        # past the save delay after the last value the gateway accepted (a loaded gateway
                        # still works through the burst after it ends): every accepted value is on disk
                        settle_until = time.monotonic() + 10.0
                        while time.time() - watcher.accepted_at < 1.5 and time.monotonic() < settle_until:
                            time.sleep(0.05)
                        gateway.kill()
                        result["kill_after_s"] = time.time() - watcher.accepted_at
                        accepted = {n: watcher.accepted[n] for n in info["names"] if n in watcher.accepted}
                        result["lost"] = lost_values(tmp / PARAMS_FILE, accepted)
                        result["accepted"] = len(accepted)
                        gateway = start_gateway(tmp, watch, udpin, tcpin)
                        deadline = time.monotonic() + 15
                        count = len(watcher.stamps)
                        while len(watcher.stamps) < count + 50 and time.monotonic() < deadline:
                            time.sleep(0.1)
                        watcher.gateway_addr = None
                        while watcher.gateway_addr is None and time.monotonic() < deadline:
                            time.sleep(0.05)
                    results.append(result)
                    print(format_row(result), flush=True)
                    time.sleep(0.5)
        finally:
            gateway.stop()
            watcher.stop()
            # the gateways' logs outlive the temporary folder, for a look at what went wrong
            Path(tempfile.gettempdir(), "imu-inbound-gateway.log").write_bytes(
                b"".join(path.read_bytes() for path in sorted(tmp.glob("gateway*.stderr"))))
    return results


def lost_values(params: Path, last: dict[str, float]) -> list[str]:
    """The accepted values the overrides file does not hold after the kill."""
    import yaml
    saved = (yaml.safe_load(params.read_text()) or {}).get("settings", {}) if params.exists() else {}
    return [f"{name}={value:g} (file: {saved.get(name)})" for name, value in last.items() if saved.get(name) != value]


def format_row(r: dict) -> str:
    extra = ""
    if "lost" in r:
        extra = (f", kill -9 {r['kill_after_s']:.2f} s after the last accepted: {len(r['lost'])} of "
                 f"{r['accepted']} last values lost {r['lost'] or ''}")
    if "newcomer_s" in r:
        extra = (f", a new client got telemetry after {r['newcomer_s']:.2f} s" if r["newcomer_s"] is not None
                 else ", a new client got NO telemetry")
    verdict = "ok" if r["gap_ms"] <= TARGET_GAP_S * 1000 else "OVER"
    return (f"{r['flood']:<16} {r['endpoint']:<7} {r['sent']:>7} sent  worst ATTITUDE gap {r['gap_ms']:6.1f} ms "
            f"{verdict}{extra}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=3.0, help="per flood and endpoint (default 3)")
    parser.add_argument("--floods", default=",".join(FLOODS))
    parser.add_argument("--endpoints", default=",".join(ENDPOINTS))
    args = parser.parse_args()
    results = run(args.seconds, args.floods.split(","), args.endpoints.split(","))
    bad = [r for r in results if r["gap_ms"] > TARGET_GAP_S * 1000 or r.get("lost") or
           ("newcomer_s" in r and r["newcomer_s"] is None)]
    print(f"{len(results) - len(bad)}/{len(results)} within target (gap <= {TARGET_GAP_S * 1000:.0f} ms, "
          f"nothing lost, newcomers served)")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
