"""PX4's parameter values on the wire (PARAM_VALUE, PARAM_SET).

PX4 sends every parameter in the float field ``param_value``: REAL32 parameters as themselves,
INT32 ones byte-wise (the integer's four bytes reinterpreted as a float,
MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE), and reads a PARAM_SET's value the same way by its
own type for the parameter. So a parameter is set with the type PX4 reported for it.
"""
from __future__ import annotations

import struct

PARAM_TYPE_INT32, PARAM_TYPE_REAL32 = 6, 9


def decode_param_value(wire_value: float, param_type: int) -> float:
    """The parameter's value from a PARAM_VALUE's ``param_value`` and ``param_type``."""
    if param_type == PARAM_TYPE_INT32:
        return float(struct.unpack("<i", struct.pack("<f", wire_value))[0])
    return float(wire_value)


def encode_param_value(value: float, param_type: int) -> float:
    """The ``param_value`` of a PARAM_SET that sets ``value`` on a parameter of ``param_type``."""
    if param_type == PARAM_TYPE_INT32:
        if value != int(value):
            raise ValueError(f"{value} is not an integer")
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)
