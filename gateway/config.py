"""The gateway's configuration: shipped defaults ← the user's YAML file ← flags.

``config/gateway.yaml`` is the one place defaults live. Every value is
checked here, so a mistake is reported as one line naming the file, the
key and what was expected, before anything opens.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from fusion.boards import ACCEL_RANGES
from fusion.estimators import ESTIMATORS
from fusion.yamlfile import parse_yaml
from gateway.errors import UserError
from gateway.mavlink.publisher import PUBLISHED

COMPONENTS = ("vehicle", "imu")


class ConfigError(UserError):
    """A configuration value that cannot be used; the message names where it came from."""


@dataclass
class GatewayConfig:
    source: str | None
    protocol: int
    frame_variant: int | None
    board: str
    accel_range: str
    rate_hz: float
    estimator: str
    sysid: int
    component: str
    outputs: list[str]
    message_rates_hz: dict[str, float] = field(default_factory=dict)
    params_file: str | None = None
    signing_key: str | None = None
    signing_unsigned_listeners: bool = False


def _read_yaml(text: str, where: str) -> dict[str, Any]:
    data = parse_yaml(text, where, ConfigError)
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a mapping of settings at the top level")
    return data


def shipped_defaults() -> dict[str, Any]:
    ref = resources.files("gateway") / "config" / "gateway.yaml"
    return _read_yaml(ref.read_text(encoding="utf-8"), "config/gateway.yaml")


def load_config(path: str | None, overrides: dict[str, Any]) -> GatewayConfig:
    """Merge the shipped defaults, the file at ``path`` (if any) and non-None ``overrides``."""
    merged = shipped_defaults()
    origin = {key: "config/gateway.yaml" for key in merged}
    if path is not None:
        p = Path(path)
        try:
            text = p.read_text(encoding="utf-8")
        except OSError as exc:
            raise ConfigError(f"config file {path}: cannot read ({exc.strerror})") from None
        user = _read_yaml(text, f"config file {path}")
        unknown = sorted(set(user) - set(GatewayConfig.__dataclass_fields__))
        if unknown:
            raise ConfigError(f"config file {path}: unknown key {', '.join(map(repr, unknown))} "
                              f"(known: {', '.join(GatewayConfig.__dataclass_fields__)})")
        rates = user.pop("message_rates_hz", None)
        if rates is not None:
            if not isinstance(rates, dict):
                raise ConfigError(f"config file {path}: message_rates_hz must map message names to Hz")
            merged["message_rates_hz"] = {**merged.get("message_rates_hz", {}), **rates}
            origin["message_rates_hz"] = f"config file {path}"
        merged.update(user)
        origin.update({key: f"config file {path}" for key in user})
    for key, value in overrides.items():
        if value is not None:
            merged[key] = value
            origin[key] = "command line"
    return _validate(merged, origin)


def _validate(raw: dict[str, Any], origin: dict[str, str]) -> GatewayConfig:
    def fail(key: str, expected: str) -> ConfigError:
        return ConfigError(f"{origin.get(key, 'config')}: {key}: expected {expected}, got {raw.get(key)!r}")

    def number(key: str, lo: float, hi: float, integer: bool = False) -> float:
        value = raw.get(key)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                or not lo <= value <= hi or (integer and int(value) != value):
            kind = "a whole number" if integer else "a number"
            raise fail(key, f"{kind} from {lo:g} to {hi:g}")
        return int(value) if integer else float(value)

    def choice(key: str, options: tuple[str, ...] | list[str]) -> str:
        value = raw.get(key)
        if str(value) not in options:
            raise fail(key, "one of " + ", ".join(options))
        return str(value)

    source = raw.get("source")
    if source is not None and (not isinstance(source, str) or not source):
        raise fail("source", "a source string such as /dev/rfcomm0,115200")
    protocol = int(choice("protocol", ("1", "2")))
    variant_text = choice("frame_variant", ("auto", "9", "10"))
    board = raw.get("board")
    if not isinstance(board, str) or not board:
        raise fail("board", "ts1, ts2 or the path of a board file")
    outputs = raw.get("outputs")
    if isinstance(outputs, str):
        outputs = [outputs]
    if not isinstance(outputs, list) or not all(isinstance(o, str) for o in outputs):
        raise fail("outputs", "a list of outputs such as udpout:127.0.0.1:14550")
    rates = raw.get("message_rates_hz") or {}
    if not isinstance(rates, dict):
        raise fail("message_rates_hz", "a mapping of message name to Hz")
    checked_rates = {}
    for name, hz in rates.items():
        if name not in PUBLISHED:
            raise ConfigError(f"{origin.get('message_rates_hz', 'config')}: message_rates_hz: "
                              f"{name!r} is not a message the gateway sends ({', '.join(PUBLISHED)})")
        if isinstance(hz, bool) or not isinstance(hz, (int, float)) or not 0 <= hz <= 1000:
            raise ConfigError(f"{origin.get('message_rates_hz', 'config')}: message_rates_hz: "
                              f"{name}: expected Hz from 0 to 1000, got {hz!r}")
        checked_rates[name] = float(hz)
    for key in ("params_file", "signing_key"):
        if raw.get(key) is not None and (not isinstance(raw[key], str) or not raw[key]):
            raise fail(key, "a file path")
    unsigned = raw.get("signing_unsigned_listeners", False)
    if not isinstance(unsigned, bool):
        raise fail("signing_unsigned_listeners", "true or false")
    return GatewayConfig(
        source=source,
        protocol=protocol,
        frame_variant=None if variant_text == "auto" else int(variant_text),
        board=board,
        accel_range=choice("accel_range", ACCEL_RANGES),
        rate_hz=number("rate_hz", 1, 10000),
        estimator=choice("estimator", list(ESTIMATORS)),
        sysid=int(number("sysid", 1, 255, integer=True)),
        component=choice("component", COMPONENTS),
        outputs=list(outputs),
        message_rates_hz=checked_rates,
        params_file=raw.get("params_file"),
        signing_key=raw.get("signing_key"),
        signing_unsigned_listeners=unsigned,
    )
