"""The gateway's configuration: shipped defaults ← the user's YAML file ← flags.

``config/gateway.yaml`` is the one place defaults live. Every value is
checked here, so a mistake is reported as one line naming the file, the
key and what was expected, before anything opens.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from importlib import resources
from typing import Any

from fusion import validation as check
from fusion.boards import ACCEL_RANGES
from fusion.estimators import ESTIMATORS
from fusion.yamlfile import parse_yaml, read_text
from gateway.errors import UserError
from gateway.mavlink.schedule import PUBLISHED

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
    ref = resources.files("gateway") / "default-config" / "gateway.yaml"
    return _read_yaml(ref.read_text(encoding="utf-8"), "config/gateway.yaml")


def load_config(path: str | None, overrides: dict[str, Any]) -> GatewayConfig:
    """Merge the shipped defaults, the file at ``path`` (if any) and non-None ``overrides``."""
    merged = shipped_defaults()
    origin = {key: "config/gateway.yaml" for key in merged}
    if path is not None:
        user = _read_yaml(read_text(path, f"config file {path}", ConfigError), f"config file {path}")
        check.known_keys(user, GatewayConfig.__dataclass_fields__, f"config file {path}", error=ConfigError)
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
    def at(key: str) -> str:
        """Where a key's value came from: the shipped defaults, a config file or the command line."""
        return f"{origin.get(key, 'config')}: {key}"

    def optional_path(key: str) -> str | None:
        return None if raw.get(key) is None else check.text(raw[key], at(key), "a file path", error=ConfigError)

    source = raw.get("source")
    if source is not None:
        check.text(source, at("source"), "a source string such as /dev/rfcomm0,115200", error=ConfigError)
    protocol = int(check.choice(raw.get("protocol"), at("protocol"), ("1", "2"), error=ConfigError))
    variant_text = check.choice(raw.get("frame_variant"), at("frame_variant"), ("auto", "9", "10"), error=ConfigError)
    board = check.text(raw.get("board"), at("board"), "ts1, ts2 or the path of a board file", error=ConfigError)
    outputs = raw.get("outputs")
    if isinstance(outputs, str):
        outputs = [outputs]
    if not isinstance(outputs, list) or not all(isinstance(o, str) for o in outputs):
        raise ConfigError(f"{at('outputs')}: expected a list of outputs such as udpout:127.0.0.1:14550, "
                          f"got {raw.get('outputs')!r}")
    rates = raw.get("message_rates_hz") or {}
    if not isinstance(rates, dict):
        raise ConfigError(f"{at('message_rates_hz')}: expected a mapping of message name to Hz, got {rates!r}")
    check.known_keys(rates, PUBLISHED, at("message_rates_hz"), error=ConfigError)
    checked_rates = {}
    for name, hz in rates.items():
        checked_rates[name] = check.number(hz, f"{at('message_rates_hz')}: {name} (Hz)", 0, 1000, error=ConfigError)
    return GatewayConfig(
        source=source,
        protocol=protocol,
        frame_variant=None if variant_text == "auto" else int(variant_text),
        board=board,
        accel_range=check.choice(raw.get("accel_range"), at("accel_range"), ACCEL_RANGES, error=ConfigError),
        rate_hz=check.number(raw.get("rate_hz"), at("rate_hz"), 1, 10000, error=ConfigError),
        estimator=check.choice(raw.get("estimator"), at("estimator"), list(ESTIMATORS), error=ConfigError),
        sysid=check.whole_number(raw.get("sysid"), at("sysid"), 1, 255, error=ConfigError),
        component=check.choice(raw.get("component"), at("component"), COMPONENTS, error=ConfigError),
        outputs=list(outputs),
        message_rates_hz=checked_rates,
        params_file=optional_path("params_file"),
        signing_key=optional_path("signing_key"),
        signing_unsigned_listeners=check.flag(raw.get("signing_unsigned_listeners", False),
                                              at("signing_unsigned_listeners"), error=ConfigError),
    )
