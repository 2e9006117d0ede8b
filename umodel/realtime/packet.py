"""The UDP packet format of the plant server and its client (version 1).

Every packet is one datagram: a fixed 36-byte little-endian header followed by ``n``
IEEE-754 doubles::

    offset size field    meaning
    0      4    magic    b"UMRT"
    4      1    version  1 (a receiver rejects any other)
    5      1    kind     HELLO=1, INFO=2, READ=3, OUTPUT=4, INPUT=5
    6      2    n        number of float64 values after the header (<= 64)
    8      4    seq      sequence number (uint32); a reply echoes the request's
    12     8    index    plant sample index k (int64; -1 where it means nothing)
    20     8    stamp    sender's monotonic clock when the packet was made, seconds
    28     8    age      seconds between the sample's instant and this reply (0 otherwise)
    36     8n   values

Kinds and their values:

* ``HELLO`` (client -> server, n = 0): ask what the server serves.
* ``INFO`` (reply to HELLO): ``[p, m, rate_hz, u_min..., u_max...]``.
* ``READ`` (client -> server, n = 0): ask for the latest sample.
* ``OUTPUT`` (reply to READ): the ``p`` measured outputs of sample ``index``.
* ``INPUT`` (client -> server): the ``m`` inputs to hold from the next sample on.

A datagram whose size is not ``36 + 8 n``, whose magic, version or kind is wrong, or that
declares more than 64 values is rejected with :class:`PacketError`; nothing else is parsed.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

from ..errors import UModelError

__all__ = ["MAGIC", "VERSION", "HEADER", "MAX_VALUES", "Packet", "PacketError", "encode",
           "decode", "HELLO", "INFO", "READ", "OUTPUT", "INPUT", "KIND_NAMES"]

MAGIC = b"UMRT"
VERSION = 1
HEADER = struct.Struct("<4sBBHIqdd")
MAX_VALUES = 64
HELLO, INFO, READ, OUTPUT, INPUT = 1, 2, 3, 4, 5
KIND_NAMES = {HELLO: "HELLO", INFO: "INFO", READ: "READ", OUTPUT: "OUTPUT", INPUT: "INPUT"}
_SEQ_MOD = 1 << 32


class PacketError(UModelError, ValueError):
    """A datagram that is not a valid packet of this format."""


@dataclass(frozen=True)
class Packet:
    """One decoded packet."""

    kind: int
    seq: int
    index: int = -1
    stamp: float = 0.0
    age: float = 0.0
    values: tuple[float, ...] = ()


def encode(kind: int, seq: int, values=(), index: int = -1, stamp: float = 0.0,
           age: float = 0.0) -> bytes:
    """Bytes of one packet; ``seq`` is taken modulo 2**32."""
    vals = np.asarray(values, dtype="<f8").ravel()
    if kind not in KIND_NAMES:
        raise PacketError(f"unknown packet kind {kind}")
    if vals.size > MAX_VALUES:
        raise PacketError(f"{vals.size} values exceed the limit of {MAX_VALUES}")
    return HEADER.pack(MAGIC, VERSION, kind, vals.size, seq % _SEQ_MOD, int(index),
                       float(stamp), float(age)) + vals.tobytes()


def decode(data: bytes) -> Packet:
    """Parse one datagram; raise :class:`PacketError` naming what is wrong."""
    if len(data) < HEADER.size:
        raise PacketError(f"{len(data)} bytes is shorter than the {HEADER.size}-byte header")
    magic, version, kind, n, seq, index, stamp, age = HEADER.unpack_from(data)
    if magic != MAGIC:
        raise PacketError(f"bad magic {magic!r} (expected {MAGIC!r})")
    if version != VERSION:
        raise PacketError(f"packet version {version}, this side speaks version {VERSION}")
    if kind not in KIND_NAMES:
        raise PacketError(f"unknown packet kind {kind}")
    if n > MAX_VALUES:
        raise PacketError(f"declares {n} values, more than {MAX_VALUES}")
    if len(data) != HEADER.size + 8 * n:
        raise PacketError(f"{len(data)} bytes, but a header declaring {n} values means "
                          f"{HEADER.size + 8 * n}")
    values = struct.unpack_from(f"<{n}d", data, HEADER.size) if n else ()
    return Packet(kind, seq, index, stamp, age, values)


def seq_newer(a: int, b: int) -> bool:
    """``a`` is later than ``b`` in uint32 serial-number arithmetic (RFC 1982)."""
    return a != b and ((a - b) % _SEQ_MOD) < (_SEQ_MOD >> 1)
