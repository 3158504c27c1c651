"""VIBRATION on the simulator's flights: what QGroundControl's vibration widget would show.

Runs the live gateway on ``--source sim:SCENARIO`` for each scenario and reads
its VIBRATION messages (levels in m/s², accelerometer clipping counts) with
pymavlink for a few seconds after a short settling time.

    python bench/vibration.py                     # still, hover, aggressive
    python bench/vibration.py --seconds 10 flight
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

from pymavlink import mavutil

from fusion.boards import STANDARD_GRAVITY_MS2
from fusion.sim import SCENARIOS
from harness.process import Gateway, free_port


def truth_ms2(scenario: str) -> float:
    """The RMS the simulator puts on each axis above 5 Hz: its vibration sines and its white noise (the
    noise's share above 5 Hz of 255 is nearly all of it)."""
    sc = SCENARIOS[scenario]
    power_g2 = sum(amp * amp / 2 for _hz, amp in sc.vibration_g) + sc.accel_noise_g ** 2
    return power_g2 ** 0.5 * STANDARD_GRAVITY_MS2


def measure(scenario: str, seconds: float) -> dict:
    port = free_port()
    with tempfile.TemporaryDirectory(prefix="imu-vibration-") as tmp:
        gateway = Gateway(["--source", f"sim:{scenario}", "--out", f"udpout:127.0.0.1:{port}", "-q"], Path(tmp))
        conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", dialect="common")
        try:
            if conn.wait_heartbeat(timeout=15) is None:
                raise SystemExit(f"sim:{scenario}: no HEARTBEAT from the gateway")
            time.sleep(1.0)       # the high-pass settles; the first window may hold the start
            rows = []
            deadline = time.monotonic() + seconds
            while time.monotonic() < deadline:
                msg = conn.recv_match(type="VIBRATION", blocking=True, timeout=1.0)
                if msg is not None:
                    rows.append(msg)
        finally:
            gateway.stop()
            conn.close()
    if not rows:
        raise SystemExit(f"sim:{scenario}: no VIBRATION")
    def axis(name: str) -> tuple[float, float]:
        values = [getattr(m, name) for m in rows[1:] or rows]
        return sum(values) / len(values), max(values)
    last = rows[-1]
    return {"scenario": scenario, "messages": len(rows), "x": axis("vibration_x"), "y": axis("vibration_y"),
            "z": axis("vibration_z"), "clipping": (last.clipping_0, last.clipping_1, last.clipping_2),
            "rate_hz": (len(rows) - 1) / ((rows[-1].time_usec - rows[0].time_usec) / 1e6) if len(rows) > 1 else 0}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("scenarios", nargs="*", default=["still", "hover", "aggressive"])
    parser.add_argument("--seconds", type=float, default=5.0)
    args = parser.parse_args()
    print(f"{'scenario':<11} {'x mean/max':>14} {'y mean/max':>14} {'z mean/max':>14}  m/s² (truth)  clipping x,y,z"
          "   rate")
    for scenario in args.scenarios:
        r = measure(scenario, args.seconds)
        print(f"{r['scenario']:<11} " + " ".join(f"{r[a][0]:6.3f}/{r[a][1]:6.3f} " for a in "xyz")
              + f"  ({truth_ms2(scenario):.3f})   {r['clipping']}   {r['rate_hz']:.2f} Hz", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
