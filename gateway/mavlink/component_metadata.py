"""Component information: the parameter metadata ground stations learn from the gateway itself.

MAVLink's component information protocol: COMPONENT_METADATA (a reply to
MAV_CMD_REQUEST_MESSAGE) gives an ``mftp://`` URI and the CRC32 of a general
metadata JSON file, which names the parameter metadata JSON file and its CRC;
the ground station reads both over MAVFTP (QGroundControl, MAVSDK's
ComponentMetadata). Both files are made from the parameter table, so they
cannot drift from it, and are served read-only from the gateway's own
virtual folder (``gateway/mavlink/ftp.py``). The formats are MAVLink's
``component_metadata/general.schema.json`` and ``parameter.schema.json``
(tests/data/component_metadata).
"""

from __future__ import annotations

import json
import math
import struct
import zlib

from pymavlink.dialects.v20 import common as mavlink

from gateway import __version__
from gateway.mavlink.parameters import INT32, Param, ParamStore

FOLDER = "/imu-gateway"
GENERAL_PATH = f"{FOLDER}/general.json"
PARAMETERS_PATH = f"{FOLDER}/parameters.json"
COMP_METADATA_TYPE_PARAMETER = 1      # common.xml's COMP_METADATA_TYPE (not in pymavlink 2.4.50)

GROUPS = {"CAL": "calibration", "MNT": "mounting", "EST": "estimator", "SR": "streams"}
# the schema's known unit "g" is grams (a ground station converts it to ounces): standard gravity
# goes as "gn"; powers as the schema writes them ("m^2")
_UNITS = {"g": "gn", "g/V": "gn/V", "1/s²": "1/s^2"}
_SIGNIFICANT_DIGITS = 5


def uri(path: str) -> str:
    return f"mftp://{path}"


def _decimal_places(param: Param, default: float) -> int:
    """What a ground station shows: whole numbers none, others five significant digits of the default."""
    if param.kind == INT32:
        return 0
    if default == 0 or not math.isfinite(default):
        return 3
    return max(0, min(7, _SIGNIFICANT_DIGITS - 1 - math.floor(math.log10(abs(default)))))


def parameter_entry(param: Param, default: float) -> dict:
    """One parameter as parameter.schema.json describes it."""
    short = param.doc.split(":")[0].split(" (")[0]
    entry: dict = {
        "name": param.name,
        # REAL32, the type PARAM_VALUE carries (param_wire.to_wire); whole numbers say so by their
        # decimal places and increment. QGroundControl takes the type from here and the value from
        # PARAM_VALUE, so the two must agree.
        "type": "Float",
        "shortDesc": short[:1].upper() + short[1:],
        "longDesc": param.doc[:1].upper() + param.doc[1:] + "." + (" Read-only." if param.apply is None else ""),
        "units": _UNITS.get(param.unit, param.unit),
        "default": default,
        "decimalPlaces": _decimal_places(param, default),
        "group": GROUPS[param.name.split("_")[0]],
        "rebootRequired": False,
    }
    if math.isfinite(param.minimum):
        entry["min"] = param.minimum
    if math.isfinite(param.maximum):
        entry["max"] = param.maximum
    if param.kind == INT32:
        entry["increment"] = 1
    if param.values:
        entry["values"] = [{"value": value, "description": text} for value, text in param.values]
    if param.bits:
        entry["bitmask"] = [{"index": index, "description": text} for index, text in param.bits]
    return entry


class ComponentMetadata:
    """The two JSON files of one parameter table, made once (a parameter's metadata does not change
    while the gateway runs: its default is the value before any override)."""

    def __init__(self, store: ParamStore, model_name: str) -> None:
        parameters = {"version": 1,   # QGroundControl reads version 1 only (see tests/data/component_metadata)
                      "parameters": [parameter_entry(p, store.defaults[p.name]) for p in store.params]}
        self.parameters = _dump(parameters)
        release = __version__.split("+")[0]
        general = {"version": 1, "vendorName": "imu-gateway", "modelName": model_name,
                   "firmwareVersion": release if release.count(".") == 2 else "0.0.0",
                   "metadataTypes": [{"type": COMP_METADATA_TYPE_PARAMETER, "uri": uri(PARAMETERS_PATH),
                                      "fileCrc": zlib.crc32(self.parameters)}]}
        self.general = _dump(general)
        self.files = {GENERAL_PATH: self.general, PARAMETERS_PATH: self.parameters}

    @property
    def general_crc(self) -> int:
        return zlib.crc32(self.general)


def _dump(data: dict) -> bytes:
    return json.dumps(data, separators=(",", ":"), ensure_ascii=False).encode()   # compact: FTP over a radio


class ComponentMetadataMessage(mavlink.MAVLink_message):
    """COMPONENT_METADATA (397), which pymavlink 2.4.50's dialects lack: the payload packed here with
    struct, framed and CRC'd (X.25 with the message's CRC extra) by pymavlink's own ``_pack``."""

    id = 397
    msgname = "COMPONENT_METADATA"
    crc_extra = 182   # from the message definition, as mavgen computes it (tests/test_mavlink_peer.py checks)

    def __init__(self, time_boot_ms: int, file_crc: int, uri: str) -> None:
        super().__init__(self.id, self.msgname)
        self.time_boot_ms, self.file_crc, self.uri = time_boot_ms, file_crc, uri

    def pack(self, mav: mavlink.MAVLink, force_mavlink1: bool = False) -> bytes:
        payload = struct.pack("<II100s", self.time_boot_ms & 0xFFFFFFFF, self.file_crc, self.uri.encode())
        return self._pack(mav, self.crc_extra, payload, force_mavlink1=force_mavlink1)
