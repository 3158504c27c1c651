"""How a parameter's value travels in PARAM_VALUE and PARAM_SET: one type for every client."""

from __future__ import annotations

import struct

from pymavlink.dialects.v20 import common as mavlink

from gateway.mavlink.parameters import INT32, REAL32, Param, Refusal


def to_wire(value: float) -> tuple[float, int]:
    """PARAM_VALUE's (param_value, param_type) for ``value``: every parameter REAL32 holding its number.

    An integer typed INT32 would have to be encoded byte-wise or C-cast, and clients disagree which:
    MAVProxy casts for every autopilot but PX4, MAVSDK casts only for ArduPilot, QGroundControl goes
    by AUTOPILOT_VERSION's capability bits. A REAL32 is read the same by all of them, and every value
    of this table is exact in a float (whole numbers here are far below 2**24). Which parameters are
    whole numbers is said by the parameter metadata (decimal places 0) and enforced on PARAM_SET.
    """
    return float(value), REAL32


_BYTEWISE = {mavlink.MAV_PARAM_TYPE_UINT8: "<Bxxx", mavlink.MAV_PARAM_TYPE_INT8: "<bxxx",
             mavlink.MAV_PARAM_TYPE_UINT16: "<Hxx", mavlink.MAV_PARAM_TYPE_INT16: "<hxx",
             mavlink.MAV_PARAM_TYPE_UINT32: "<I", mavlink.MAV_PARAM_TYPE_INT32: "<i"}


def from_wire(param: Param, wire_type: int, wire_value: float) -> float | Refusal:
    """The value a PARAM_SET means, in whichever form a client sends it.

    REAL32 (or 0) is the number itself: MAVProxy's ``param set``, MAVSDK's set of a REAL32, ArduPilot's
    rule. An integer type is what a client that once read this parameter as INT32 sends (older
    gateways said INT32): byte-wise (MAVSDK, QGroundControl for a generic autopilot) or C-cast
    (pymavlink's plain ``param_set_send``). The byte-wise reading is taken unless only the C-cast one
    is a valid value: a byte-wise integer of this table's size is a denormal float, never a whole
    number like 4.0.
    """
    if wire_type in _BYTEWISE:
        if param.kind != INT32:
            return Refusal("a REAL32 parameter takes REAL32")
        value = float(struct.unpack(_BYTEWISE[wire_type], struct.pack("<f", wire_value))[0])
        if not param.minimum <= value <= param.maximum and float(wire_value).is_integer() \
                and param.minimum <= wire_value <= param.maximum:
            return float(wire_value)
        return value
    if wire_type in (REAL32, 0):
        return float(wire_value)
    return Refusal(f"parameter type {wire_type} is not supported")
