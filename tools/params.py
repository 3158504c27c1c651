"""``imu-gateway params``: the MAVLink parameter table a ground station will see, without one."""

from __future__ import annotations

import argparse

from gateway.commandline import add_pipeline_options, load_pipeline_config
from gateway.mavlink.param_file import default_params_path
from gateway.mavlink.parameters import INT32
from gateway.mavlink.service import build_service
from gateway.pipeline import build_pipeline

SUMMARY = "list the MAVLink parameters (calibration, mounting, tuning, rates)"


def register(sub: argparse._SubParsersAction, summary: str) -> None:
    parser = sub.add_parser("params", help=summary,
                            description="List every MAVLink parameter with its value (overrides applied), "
                                        "type, unit and meaning, for the board, range and estimator chosen.")
    add_pipeline_options(parser, outputs=False)
    parser.set_defaults(func=show_params)


def show_params(args: argparse.Namespace) -> int:
    cfg, calibration = load_pipeline_config(args)
    pipeline = build_pipeline(cfg, calibration, [])
    store = build_service(pipeline, [], cfg.params_file or default_params_path(args.config)).params
    print(f"{len(store)} parameters, {calibration.board.name} at {calibration.accel_range}, "
          f"estimator {cfg.estimator}, overrides from {store.path}")
    for param in store.params:
        value = param.get()
        shown = f"{int(value)}" if param.kind == INT32 else f"{value:.6g}"
        flags = " (read-only)" if param.apply is None else " *" if param.name in store.overridden else ""
        print(f"{param.name:<16} {'whole' if param.kind == INT32 else 'real':<5} {shown:>12} "
              f"{param.unit:<8} {param.doc}{flags}")
    print("* set by a ground station (from the overrides file)")
    return 0
