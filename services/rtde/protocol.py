"""UR's Real-Time Data Exchange (RTDE) on the wire, as a controller speaks it: pure, bytes in, bytes out.

Every package is a header (uint16 size of the whole package, uint8 command) and a payload, big-endian
(Universal Robots, "Real-Time Data Exchange (RTDE) Guide"). Protocol version 2 adds the output
frequency to the output setup and the recipe id to every data package; version 1 has neither.
"""
from __future__ import annotations

import enum
import struct

HEADER = struct.Struct(">HB")
MAX_PACKAGE_BYTES = 4096          # no package of this protocol comes near it; larger is garbage


class Cmd(enum.IntEnum):
    REQUEST_PROTOCOL_VERSION = 86      # 'V'
    GET_URCONTROL_VERSION = 118        # 'v'
    TEXT_MESSAGE = 77                  # 'M'
    DATA_PACKAGE = 85                  # 'U'
    CONTROL_PACKAGE_SETUP_OUTPUTS = 79  # 'O'
    CONTROL_PACKAGE_SETUP_INPUTS = 73   # 'I'
    CONTROL_PACKAGE_START = 83          # 'S'
    CONTROL_PACKAGE_PAUSE = 80          # 'P'


# UR's data types and their struct codes (network order).
TYPES = {"BOOL": "?", "UINT8": "B", "UINT32": "I", "UINT64": "Q", "INT32": "i", "DOUBLE": "d",
         "VECTOR3D": "3d", "VECTOR6D": "6d", "VECTOR6INT32": "6i", "VECTOR6UINT32": "6I"}
WIDTH = {"VECTOR3D": 3, "VECTOR6D": 6, "VECTOR6INT32": 6, "VECTOR6UINT32": 6}

# Text message levels (version 2): what a controller tags its messages with.
EXCEPTION, ERROR, WARNING, INFO = 0, 1, 2, 3


class ProtocolError(ValueError):
    """Bytes that are not RTDE: the connection is closed."""


def package(cmd: int, payload: bytes = b"") -> bytes:
    return HEADER.pack(HEADER.size + len(payload), int(cmd)) + payload


class PackageReader:
    """Splits a byte stream into (command, payload) packages."""

    def __init__(self):
        self._buf = bytearray()

    def feed(self, data: bytes) -> list[tuple[int, bytes]]:
        self._buf += data
        out = []
        while len(self._buf) >= HEADER.size:
            size, cmd = HEADER.unpack_from(self._buf)
            if size < HEADER.size or size > MAX_PACKAGE_BYTES:
                raise ProtocolError(f"package size {size} outside {HEADER.size}..{MAX_PACKAGE_BYTES}")
            if len(self._buf) < size:
                break
            out.append((cmd, bytes(self._buf[HEADER.size:size])))
            del self._buf[:size]
        return out


def struct_of(types: list[str]) -> struct.Struct:
    return struct.Struct(">" + "".join(TYPES[t] for t in types))


def flatten(types: list[str], values: list) -> list:
    """The values of a recipe as struct.pack takes them (vectors spread out)."""
    out = []
    for t, v in zip(types, values):
        if t in WIDTH:
            out.extend(v)
        else:
            out.append(v)
    return out


def unflatten(types: list[str], flat: tuple) -> list:
    out, at = [], 0
    for t in types:
        n = WIDTH.get(t, 1)
        out.append(tuple(flat[at:at + n]) if t in WIDTH else flat[at])
        at += n
    return out


def text_message(message: str, source: str, level: int, version: int = 2) -> bytes:
    """A TEXT_MESSAGE from the controller (version 1: a level byte and the message only)."""
    msg = message.encode()[:255]
    if version == 1:
        return package(Cmd.TEXT_MESSAGE, bytes([level]) + msg)
    src = source.encode()[:255]
    return package(Cmd.TEXT_MESSAGE, bytes([len(msg)]) + msg + bytes([len(src)]) + src + bytes([level]))
