"""The estimator benchmark: every estimator and the open AHRS libraries on data no estimator's model made.

Trials (each through board TS2 at 4 g into 12-bit counts, protocol-1 bytes and
the gateway's decoder, calibration and rail detector, as ``imu-gateway
evaluate`` does):

- the 14 BROAD recordings in ``../shared/datasets/broad`` (real IMU, optical
  truth; D. Laidig, M. Caruso, A. Cereatti, T. Seel, "BROAD — A Benchmark for
  Robust Inertial Orientation Estimation", Data 6 (7), 2021,
  doi:10.3390/data6070072, CC BY 4.0), scored by inclination RMS over their
  movement phase; skipped, with the reason printed, where the folder is absent;
- the same recordings from the end of their still start (``fusion.recordings.started_in_motion``), shown
  beside them with no target: a recording that begins in motion;
- the development flight ``../shared/datasets/blackbird/clover_5mps_last91s.csv`` (a real
  quadrotor, airborne throughout, Vicon truth; Blackbird, A. Antonini et al., IJRR 2020, MIT),
  scored by inclination RMS after a 5 s warm-up, whole and over its first and last 30 s;
  skipped, with the reason printed, where it is absent;
- simulated flights (``fusion.sim``): the simulator's aggressive flight moving
  from the first sample (gyro bias up to ±3 °/s) and the same kind of flight
  joined mid-way; broadband hand-held and helicopter motion (random tones
  over 0.05–5 Hz, rotor vibration) at 510 and 286 Hz; a flip that rails the
  gyro; accelerometer clipping under vibration bursts. Scored by roll and
  pitch RMS;
- a board swung at the end of a runner's arm (``fusion.trials.swinging_arm_trial``,
  rigid-body kinematics: centripetal and footfall acceleration of 2–4 g) at 200 and 510 Hz;
- a board turned about a grip 11 cm from the sensor (``fusion.trials``' ``gripped`` style, rigid-body
  kinematics), moving from the first sample and after a 5 s still start, shown with no target.

Peers get one tuning each for the whole benchmark (``fusion.peers.TUNED``,
chosen by ``bench/peer_tuning.py``, a grid on the benchmark's own trials) and the
gyro bias from the still start where there is one. VQF (``vqf``, its
published defaults) is the yardstick every group is also scored against.

Checks (exit status 1 when one fails, each listed): on every BROAD trial the default is no
worse than the best peer and the geometric mean of default ÷ best peer is ≤
0.8; on every simulated scenario the default's roll and pitch RMS are ≤ 0.8 ×
the best peer's; per group (BROAD, the development flight, the simulated flights) the
geometric mean of default ÷ VQF (inclination RMS) is ≤ 0.8 and no trial is above 1.0 × VQF;
swung, within 1.5 × VQF; on the flight, the default is no worse than the best peer and its
last 30 s no worse than its first 30 s; the default's median update() cost is ≤ 15 µs.

The table goes to ``bench/results/estimators.md`` and into README.md and
docs/estimator.md between their ``bench:estimators`` markers.

    .venv/bin/python bench/estimators.py            # ~10-15 min on one core with --jobs 1
    .venv/bin/python bench/estimators.py --quick    # a few trials, short flights: for iterating
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import re
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import NamedTuple

import numpy as np

from fusion.boards import load_board
from fusion.estimators import DEFAULT_ESTIMATOR, ESTIMATORS
from fusion.evaluation import (
    Score,
    errors,
    fed_from_calibration,
    first_and_last_rms_deg,
    run,
    score,
    settled_after_s,
)
from fusion.peers import PEERS
from fusion.recordings import (
    BLACKBIRD_CITATION,
    BROAD_CITATION,
    FLIGHT_WARMUP_S,
    ReferenceTrial,
    read_blackbird,
    read_broad,
    started_in_motion,
)
from fusion.sim import SCENARIOS
from fusion.trials import (
    BROADBAND_STYLES,
    KNOCK_RATE_DPS,
    broadband_trial,
    clipped_vibration_trial,
    knocked_still_trial,
    railed_flip_trial,
    scenario_trial,
    swinging_arm_trial,
)
from tools.evaluate import replay_through_gateway

ROOT = Path(__file__).resolve().parent.parent
BROAD_DIR = ROOT.parent / "shared" / "datasets" / "broad"
FLIGHT = ROOT.parent / "shared" / "datasets" / "blackbird" / "clover_5mps_last91s.csv"
RESULTS = ROOT / "bench" / "results" / "estimators.md"
# the files that show the table, between MARKERS
COPIES = (ROOT / "README.md", ROOT / "docs" / "estimator.md")
MARKERS = ("<!-- bench:estimators -->", "<!-- /bench:estimators -->")
MARGIN = 0.8
MAX_COST_US = 15.0
YARDSTICK = "vqf"               # what a user would pick off the shelf: every group is scored against it
SWING_MARGIN = 1.5              # swung and run with: within this × VQF
WINDOW_S = 30.0                 # the flight's error over time: its first and last this long after the warm-up
QUICK_BROAD = ("01", "06", "15", "18", "29")


class TrialSpec(NamedTuple):
    """How to make one trial (picklable, for the worker processes)."""

    scenario: str        # the row it is scored in
    kind: str            # broad | broad-moving | blackbird | flight | broadband | grip | flip | clip | swing
    arg: str             # file, scenario or style name
    seconds: float
    rate_hz: float
    seed: int
    start_s: float = 0.0


def make_trial(spec: TrialSpec) -> ReferenceTrial:
    if spec.kind == "broad":
        return read_broad(spec.arg)
    if spec.kind == "broad-moving":
        return started_in_motion(read_broad(spec.arg))
    if spec.kind == "blackbird":
        return read_blackbird(spec.arg)
    if spec.kind == "swing":
        return swinging_arm_trial(spec.rate_hz, spec.seed, spec.seconds)
    if spec.kind == "flight":
        scenario = SCENARIOS[spec.arg]
        if spec.start_s == 0.0:
            # moving from the first sample: no still start, no fade-in
            scenario = dataclasses.replace(scenario, still_start_s=0.0, motion_ramp_s=0.0)
        return scenario_trial(scenario, spec.seconds, spec.rate_hz, spec.seed, spec.start_s)
    if spec.kind == "broadband":
        return broadband_trial(spec.arg, spec.seconds, spec.rate_hz, spec.seed, spec.start_s)
    if spec.kind == "grip":
        style = dataclasses.replace(BROADBAND_STYLES["gripped"], still_start_s=float(spec.arg))
        return broadband_trial(style, spec.seconds, spec.rate_hz, spec.seed)
    if spec.kind == "flip":
        return railed_flip_trial(spec.rate_hz, spec.seed)
    return clipped_vibration_trial(spec.rate_hz, spec.seed)


def trial_specs(quick: bool) -> tuple[list[TrialSpec], str | None]:
    """The benchmark's trials, and why BROAD is missing if it is."""
    specs = []
    skipped = None
    if BROAD_DIR.is_dir():
        for path in sorted(BROAD_DIR.glob("*.mat")):
            if not quick or path.name[:2] in QUICK_BROAD:
                specs.append(TrialSpec(path.stem, "broad", str(path), 0.0, 0.0, 0))
                specs.append(TrialSpec(f"{path.stem} in motion", "broad-moving", str(path), 0.0, 0.0, 0))
    else:
        skipped = f"BROAD trials skipped: {BROAD_DIR} not found"
    if FLIGHT.exists():
        specs.append(TrialSpec(FLIGHT.stem, "blackbird", str(FLIGHT), 0.0, 0.0, 0))
    else:
        skipped = (skipped + "; " if skipped else "") + f"the development flight skipped: {FLIGHT} not found"
    seconds, seeds = (15.0, (0,)) if quick else (30.0, (0, 1))
    for seed in seeds:
        specs += [
            TrialSpec("flight, moving start", "flight", "aggressive", seconds, 510.0, seed),
            TrialSpec("flight, joined mid-way", "flight", "aggressive", seconds, 510.0, seed, 30.0),
            TrialSpec("hand-held broadband 510 Hz", "broadband", "handheld", seconds, 510.0, seed),
            TrialSpec("hand-held broadband 286 Hz", "broadband", "handheld", seconds, 286.0, seed),
            TrialSpec("helicopter broadband 510 Hz, moving start", "broadband", "helicopter", seconds, 510.0, seed),
            TrialSpec("helicopter broadband 286 Hz, joined mid-way", "broadband", "helicopter", seconds, 286.0,
                      seed, 20.0),
        ]
    specs += [TrialSpec("swinging arm 200 Hz", "swing", "", 30.0, 200.0, seed) for seed in seeds]
    specs += [TrialSpec(name, "grip", still_s, 2 * seconds, 286.0, seed) for seed in seeds
              for name, still_s in (("turned about a grip, moving from the first sample", "0"),
                                    ("turned about a grip, after a 5 s still start", "5"))]
    specs += [TrialSpec("swinging arm 510 Hz", "swing", "", 30.0, 510.0, seed + 10) for seed in seeds]
    specs += [TrialSpec("railed gyro flip", "flip", "", 30.0, 510.0, 0),
              TrialSpec("accelerometer clipping under vibration", "clip", "", 40.0, 510.0, 0)]
    return specs, skipped


Windows = dict[str, tuple[float, float]]     # per estimator: inclination RMS (°) of the first and last WINDOW_S


def _task(task: tuple[TrialSpec, tuple[str, ...]]) -> tuple[TrialSpec, list[Score], Windows]:
    spec, names = task
    trial = make_trial(spec)
    calibration = load_board("ts2").calibration("4g")
    replay = replay_through_gateway(trial, calibration)
    runs = [run(name, trial, replay.fed) for name in names]
    windows = ({r.estimator: first_and_last_rms_deg(r, trial, FLIGHT_WARMUP_S, WINDOW_S) for r in runs}
               if spec.kind == "blackbird" else {})
    return spec, [score(r, trial) for r in runs], windows


def _rows(results: list[tuple[TrialSpec, list[Score], Windows]], names: list[str]) -> dict[str, dict[str, Score]]:
    """Per scenario row: each estimator's score, RMS pooled over the seeds (root mean square of per-seed RMS)."""
    rows: dict[str, dict[str, list[Score]]] = {}
    for spec, scores, _ in results:
        for s in scores:
            rows.setdefault(spec.scenario, {}).setdefault(s.estimator, []).append(s)
    pooled: dict[str, dict[str, Score]] = {}
    for scenario, by_name in rows.items():
        pooled[scenario] = {}
        for name in names:
            runs = by_name[name]
            pooled[scenario][name] = Score(name, _pooled(runs, "inclination_rms_deg"), _pooled(runs, "roll_rms_deg"),
                                           _pooled(runs, "pitch_rms_deg"), float(np.median([r.cost_us for r in runs])))
    return pooled


def _pooled(runs: list[Score], attr: str) -> float:
    return math.sqrt(float(np.mean([getattr(r, attr) ** 2 for r in runs])))


def _best_peer(scores: dict[str, Score], attr: str) -> tuple[str, float]:
    name = min((n for n in scores if n in PEERS), key=lambda n: getattr(scores[n], attr))
    return name, getattr(scores[name], attr)


def _gm(values: list[float]) -> float:
    return math.exp(float(np.mean(np.log(values))))


def _vqf_checks(group: str, ratios: dict[str, float], failures: list[str], limit: float = 1.0,
                mean_limit: float | None = MARGIN) -> str:
    """The default ÷ VQF checks of one group (no trial above ``limit``, the geometric mean ≤ ``mean_limit``)."""
    for trial, ratio in ratios.items():
        if ratio > limit:
            failures.append(f"{group} {trial}: {DEFAULT_ESTIMATOR} {ratio:.2f} × {YARDSTICK} (> {limit:g})")
    gm = _gm(list(ratios.values()))
    if mean_limit is not None and gm > mean_limit:
        failures.append(f"{group}: geometric mean of {DEFAULT_ESTIMATOR} ÷ {YARDSTICK} {gm:.2f} > {mean_limit:g}")
    return f"{gm:.2f}"


def _short_names(names: list[str]) -> dict[str, str]:
    """Column headers: the long estimator names shortened."""
    return {n: n.replace("angular-kalman", "ang.-kalman").replace("complementary", "compl.") for n in names}


def _to_yardstick_table(out: list[str], rows: dict[str, dict[str, Score]], names: list[str], scenarios: list[str],
                        title: str) -> dict[str, float]:
    """Append one inclination table with its default ÷ VQF column to ``out``; those ratios per scenario."""
    short = _short_names(names)
    out += ["", title, "", "| scenario | " + " | ".join(short[n] for n in names) + f" | default ÷ {YARDSTICK} |",
            "|---|" + "---:|" * (len(names) + 1)]
    ratios = {}
    for sc in scenarios:
        s = rows[sc]
        ratios[sc] = s[DEFAULT_ESTIMATOR].inclination_rms_deg / s[YARDSTICK].inclination_rms_deg
        out.append(f"| {sc} | " + " | ".join(f"{s[n].inclination_rms_deg:.2f}" for n in names)
                   + f" | {ratios[sc]:.2f} |")
    return ratios


def report(results: list[tuple[TrialSpec, list[Score], Windows]], names: list[str], skipped: str | None
           ) -> tuple[str, list[str]]:
    """The markdown tables and the failed checks."""
    rows = _rows(results, names)
    kinds = {spec.scenario: spec.kind for spec, _, _ in results}
    windows = {spec.scenario: w for spec, _, w in results if w}
    failures: list[str] = []
    short = _short_names(names)
    out = []
    if skipped:
        out += [f"*{skipped}*", ""]
    vs = f"default ÷ {YARDSTICK}"
    group_ratios: dict[str, str] = {}
    broad = [sc for sc in rows if kinds[sc] == "broad"]
    if broad:
        out += [f"**BROAD recordings** — inclination RMS (°) over the movement phase, through TS2 at 4 g. "
                f"Data: {BROAD_CITATION}.", "",
                "| trial | " + " | ".join(short[n] for n in names) + f" | best peer | default ÷ best | {vs} |",
                "|---|" + "---:|" * (len(names) + 3)]
        ratios, to_vqf = [], {}
        for sc in broad:
            s = rows[sc]
            peer, best = _best_peer(s, "inclination_rms_deg")
            mine = s[DEFAULT_ESTIMATOR].inclination_rms_deg
            ratio = mine / best
            ratios.append(ratio)
            to_vqf[sc] = mine / s[YARDSTICK].inclination_rms_deg
            out.append(f"| {sc} | " + " | ".join(f"{s[n].inclination_rms_deg:.2f}" for n in names)
                       + f" | {peer} | {ratio:.2f} | {to_vqf[sc]:.2f} |")
            if ratio > 1.0:
                failures.append(f"BROAD {sc}: {DEFAULT_ESTIMATOR} {mine:.2f}° worse than {peer} {best:.2f}°")
        gm = _gm(ratios)
        gms = [_gm([rows[sc][n].inclination_rms_deg for sc in broad]) for n in names]
        group_ratios["BROAD"] = _vqf_checks("BROAD", to_vqf, failures)
        out.append("| *geometric mean* | " + " | ".join(f"*{v:.2f}*" for v in gms)
                   + f" | | *{gm:.2f}* | *{group_ratios['BROAD']}* |")
        out.append("")
        if gm > MARGIN:
            failures.append(f"BROAD geometric mean of {DEFAULT_ESTIMATOR} ÷ best peer {gm:.2f} > {MARGIN}")
    moving = [sc for sc in rows if kinds[sc] == "broad-moving"]
    shown: dict[str, str] = {}
    if moving:
        out += [f"**BROAD started in motion** — the same recordings from the end of their still start, scored after "
                f"{FLIGHT_WARMUP_S:g} s: no still period gives the gyro bias first, as in a recording that begins "
                "moving. Inclination RMS (°); shown, not a target.", "",
                "| trial | " + " | ".join(short[n] for n in names) + f" | best peer | {vs} |",
                "|---|" + "---:|" * (len(names) + 2)]
        to_vqf = {}
        for sc in moving:
            s = rows[sc]
            peer, _ = _best_peer(s, "inclination_rms_deg")
            to_vqf[sc] = s[DEFAULT_ESTIMATOR].inclination_rms_deg / s[YARDSTICK].inclination_rms_deg
            out.append(f"| {sc.removesuffix(' in motion')} | " + " | ".join(
                f"{s[n].inclination_rms_deg:.2f}" for n in names) + f" | {peer} | {to_vqf[sc]:.2f} |")
        gms = [_gm([rows[sc][n].inclination_rms_deg for sc in moving]) for n in names]
        shown["BROAD started in motion"] = f"{_gm(list(to_vqf.values())):.2f}"
        out += ["| *geometric mean* | " + " | ".join(f"*{v:.2f}*" for v in gms)
                + f" | | *{shown['BROAD started in motion']}* |", ""]
    for sc in [sc for sc in rows if kinds[sc] == "blackbird"]:
        s, w = rows[sc], windows.get(sc, {})
        out += [f"**Development flight** `{sc}`: a real quadrotor flight, airborne throughout (no still moment), "
                f"100 Hz, Vicon truth, through TS2 at 4 g; inclination RMS (°) after a {FLIGHT_WARMUP_S:g} s "
                f"warm-up, and over its first and last {WINDOW_S:g} s after it. Data: {BLACKBIRD_CITATION}.", "",
                "| window | " + " | ".join(short[n] for n in names) + f" | best peer | {vs} |",
                "|---|" + "---:|" * (len(names) + 2)]
        peer, best = _best_peer(s, "inclination_rms_deg")
        mine = s[DEFAULT_ESTIMATOR].inclination_rms_deg
        ratio = mine / s[YARDSTICK].inclination_rms_deg
        out.append("| whole | " + " | ".join(f"{s[n].inclination_rms_deg:.2f}" for n in names)
                   + f" | {peer} | {ratio:.2f} |")
        for i, label in enumerate((f"first {WINDOW_S:g} s", f"last {WINDOW_S:g} s")):
            out.append(f"| {label} | " + " | ".join(f"{w[n][i]:.2f}" for n in names) + " | | "
                       + f"{w[DEFAULT_ESTIMATOR][i] / w[YARDSTICK][i]:.2f} |")
        out.append("")
        group_ratios["development flight"] = _vqf_checks("development flight", {sc: ratio}, failures)
        if mine > best:
            failures.append(f"development flight: {DEFAULT_ESTIMATOR} {mine:.2f}° worse than {peer} {best:.2f}°")
        first, last = w[DEFAULT_ESTIMATOR]
        if last > first:
            failures.append(f"development flight: {DEFAULT_ESTIMATOR}'s error grows, {first:.2f}° in the first "
                            f"{WINDOW_S:g} s, {last:.2f}° in the last")
    sims = [sc for sc in rows if kinds[sc] not in ("broad", "broad-moving", "blackbird", "swing", "grip")]
    out += ["**Simulated flights** (`fusion.sim`, not any estimator's model) — roll / pitch RMS (°); "
            f"the last column: inclination RMS, {vs}.", "",
            "| scenario | " + " | ".join(short[n] for n in names)
            + f" | best peer roll / pitch | ratio roll / pitch | {vs} |",
            "|---|" + "---:|" * (len(names) + 3)]
    to_vqf = {}
    for sc in sims:
        s = rows[sc]
        cells = [f"{s[n].roll_rms_deg:.2f} / {s[n].pitch_rms_deg:.2f}" for n in names]
        (proll, broll), (ppitch, bpitch) = _best_peer(s, "roll_rms_deg"), _best_peer(s, "pitch_rms_deg")
        rr, rp = s[DEFAULT_ESTIMATOR].roll_rms_deg / broll, s[DEFAULT_ESTIMATOR].pitch_rms_deg / bpitch
        to_vqf[sc] = s[DEFAULT_ESTIMATOR].inclination_rms_deg / s[YARDSTICK].inclination_rms_deg
        out.append(f"| {sc} | " + " | ".join(cells) + f" | {broll:.2f} ({proll}) / {bpitch:.2f} ({ppitch}) "
                   f"| {rr:.2f} / {rp:.2f} | {to_vqf[sc]:.2f} |")
        for axis, ratio in (("roll", rr), ("pitch", rp)):
            if ratio > MARGIN:
                failures.append(f"{sc}: {DEFAULT_ESTIMATOR} {axis} {ratio:.2f} × the best peer (> {MARGIN})")
    if to_vqf:
        group_ratios["simulated flights"] = _vqf_checks("simulated", to_vqf, failures)
    swings = [sc for sc in rows if kinds[sc] == "swing"]
    if swings:
        swung = _to_yardstick_table(
            out, rows, names, swings,
            f"**Swung at the end of an arm** (`fusion.trials.swinging_arm_trial`: a runner's arm, 2–4 g of "
            f"centripetal and footfall acceleration) — inclination RMS (°); target ≤ {SWING_MARGIN:g} × {YARDSTICK}.")
        group_ratios["swung"] = _vqf_checks("swung", swung, failures, SWING_MARGIN, None)
    grips = [sc for sc in rows if kinds[sc] == "grip"]
    if grips:
        gripped = _to_yardstick_table(
            out, rows, names, grips,
            "**Turned about a grip** (`fusion.trials`' `gripped` style: the sensor 11 cm from the point the hand "
            "turns the board about, 0.1–0.3 g of centripetal and tangential acceleration, 286 Hz) — inclination "
            "RMS (°); shown, not a target.")
        shown["turned about a grip"] = f"{_gm(list(gripped.values())):.2f}"
    # (over the benchmark's own trials: the ones shown started in motion would weigh BROAD twice)
    costs = {n: float(np.median([rows[sc][n].cost_us for sc in rows if kinds[sc] != "broad-moving"])) for n in names}
    out += ["", "Median cost of one `update()` (µs, this machine, Python): "
            + ", ".join(f"{n} {costs[n]:.1f}" for n in names) + "."]
    out += ["", f"**{DEFAULT_ESTIMATOR} ÷ {YARDSTICK}**, geometric mean of inclination RMS per group: "
            + ", ".join(f"{g} {r}" for g, r in group_ratios.items())
            + "".join(f"; {g} {r} (shown, not a target)" for g, r in shown.items()) + "."]
    if costs[DEFAULT_ESTIMATOR] > MAX_COST_US:
        failures.append(f"{DEFAULT_ESTIMATOR} costs {costs[DEFAULT_ESTIMATOR]:.1f} µs per sample (> {MAX_COST_US})")
    return "\n".join(out) + "\n", failures


def recovery_lines() -> tuple[list[str], list[str]]:
    """How fast the default comes back (the start, knock and rail targets of docs/estimator.md's "Tests of
    the core"), on fusion.trials data."""
    calibration = load_board("ts2").calibration("4g")
    cases = []
    rotation = dataclasses.replace(BROADBAND_STYLES["handheld"], still_start_s=0.0, position_rms_m=0.0,
                                 tilt_rms_deg=20.0, yaw_rate_rms_dps=40.0)
    for seed in (1, 2, 3):
        trial = broadband_trial(rotation, 20.0, 510.0, seed)
        cases.append((f"moving start, broadband rotation, seed {seed}", trial,
                      fed_from_calibration(trial, calibration), 0.0, 2.0))
    for angle in (120.0, 179.0):
        trial = knocked_still_trial([(4.0, angle)], 14.0)
        cases.append((f"knocked {angle:g}° on a still board", trial, fed_from_calibration(trial, calibration),
                       4.0 + angle / KNOCK_RATE_DPS, 1.0))
    trial = railed_flip_trial(510.0, 0)
    cases.append(("railed flip (900 °/s on a ±500 °/s gyro)", trial,
                  replay_through_gateway(trial, calibration).fed, 8.8, 1.0))
    lines = ["", f"**Recovery of {DEFAULT_ESTIMATOR}** (time until the roll and pitch errors stay within the "
             "limit; target ≤ 5 s):", "", "| case | limit | time (s) |", "|---|---:|---:|"]
    failures = []
    for name, trial, fed, event_s, limit in cases:
        err = np.abs(errors(run(DEFAULT_ESTIMATOR, trial, fed), trial)[:, 1:]).max(axis=1)
        seconds = settled_after_s(err, trial.t_s, event_s, limit)
        lines.append(f"| {name} | {limit:g}° | {seconds:.2f} |")
        if seconds > 5.0:
            failures.append(f"{name}: {seconds:.2f} s to within {limit:g}°")
    return lines, failures


def write_results(table: str, failures: list[str], quick: bool) -> None:
    verdict = ("All checks pass." if not failures else
               "Checks that fail:\n\n" + "\n".join(f"- {f}" for f in failures))
    text = (f"<!-- written by bench/estimators.py{' --quick' if quick else ''}; do not edit -->\n"
            f"{table}\n{verdict}\n")
    if quick:
        print("--quick: not written to", RESULTS)
        return
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(text, encoding="utf-8")
    print(f"wrote {RESULTS}")
    start, end = MARKERS
    for path in COPIES:
        current = path.read_text(encoding="utf-8") if path.exists() else ""
        if start in current and end in current:
            pattern = re.compile(re.escape(start) + ".*?" + re.escape(end), re.S)
            path.write_text(pattern.sub(lambda _: f"{start}\n{text}{end}", current), encoding="utf-8")
            print(f"copied it into {path.relative_to(ROOT)}")
        else:
            print(f"{path.relative_to(ROOT)} has no {start} markers: not copied")


def benchmark(quick: bool, jobs: int) -> int:
    names = [*ESTIMATORS, *PEERS]
    specs, skipped = trial_specs(quick)
    if skipped:
        print(skipped)
    tasks = [(spec, tuple(names)) for spec in specs]
    # the longest (BROAD) first, so the pool ends together
    with ProcessPoolExecutor(jobs) as pool:
        results = list(pool.map(_task, tasks))
    table, failures = report(results, names, skipped)
    lines, late = recovery_lines()
    table += "\n".join(lines) + "\n"
    failures += late
    print(table)
    for line in failures or ["all checks pass"]:
        print(("FAIL: " if failures else "") + line)
    write_results(table, failures, quick)
    return 1 if failures else 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="five BROAD trials, one seed of 15 s: for iterating")
    parser.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    args = parser.parse_args()
    return benchmark(args.quick, args.jobs)


if __name__ == "__main__":
    sys.exit(main())
