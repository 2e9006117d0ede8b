"""The UDP packet format of the plant server and its client (version 2).

Every packet is one datagram: a fixed 52-byte little-endian header, ``n`` IEEE-754
doubles, and, when the two sides share a key, a 16-byte MAC::

    offset size field    meaning
    0      4    magic    b"UMRT"
    4      1    version  2 (a receiver rejects any other)
    5      1    kind     HELLO=1, INFO=2, READ=3, OUTPUT=4, INPUT=5, REFUSE=6, BYE=7
    6      1    flags    bit 0: a MAC follows the values; the other bits are 0
    7      1    n        number of float64 values after the header (<= 64)
    8      4    seq      sequence number (uint32); a reply echoes the request's
    12     8    session  the session the server granted (uint64; 0 in HELLO)
    20     8    nonce    the client's random nonce of the session (uint64)
    28     8    index    plant sample index k (int64; -1 where it means nothing)
    36     8    stamp    sender's monotonic clock when the packet was made, seconds
    44     8    age      seconds between the sample's instant and this reply (0 otherwise)
    52     8n   values
    52+8n  16   mac      HMAC-SHA256 of all the bytes before it under the shared key,
                         truncated to 16 bytes (only if flags bit 0 is set)

Kinds and their values:

* ``HELLO`` (client -> server, n = 0): open a session; ``nonce`` is the client's fresh
  random 64-bit nonce, ``session`` is 0.
* ``INFO`` (reply to HELLO): ``[p, m, rate_hz, u_min..., u_max...]``; ``nonce`` echoes the
  HELLO's, ``session`` is the server's fresh random session number. Every later packet of
  either side carries both.
* ``READ`` (client -> server, n = 0): ask for the latest sample.
* ``OUTPUT`` (reply to READ): the ``p`` measured outputs of sample ``index``, then three
  counters of the session: ``[y_1..y_p, inputs_accepted, inputs_rejected,
  packets_refused]`` (inputs of the live session the server applied; inputs of it the
  server rejected, out of the sequence window; packets not of it the server refused since
  the session began: forged, malformed, unauthenticated, from another address).
* ``INPUT`` (client -> server): the ``m`` inputs to hold from the next sample on.
* ``REFUSE`` (server -> client): the request with this ``seq`` was refused; ``[code]``,
  one of :data:`REFUSE_REASONS`.
* ``BYE`` (client -> server, n = 0): the session ends (the safe input was written).

A datagram whose size is not ``52 + 8 n`` (``+ 16`` with a MAC), whose magic, version,
kind or flags are wrong, or that declares more than 64 values is rejected with
:class:`PacketError`; nothing else is parsed. :func:`decode` with a key says whether the
MAC is present and right (:attr:`Packet.authentic`); the receiver decides.
"""

from __future__ import annotations

import hashlib
import hmac
import struct
from dataclasses import dataclass

import numpy as np

from ..errors import UModelError

__all__ = ["MAGIC", "VERSION", "HEADER", "MAX_VALUES", "MAC_SIZE", "Packet", "PacketError",
           "encode", "decode", "HELLO", "INFO", "READ", "OUTPUT", "INPUT", "REFUSE", "BYE",
           "KIND_NAMES", "REFUSE_REASONS", "NO_SESSION", "BUSY", "KEY_REQUIRED", "NO_KEY",
           "BAD_MAC", "seq_ahead"]

MAGIC = b"UMRT"
VERSION = 2
HEADER = struct.Struct("<4sBBBBIQQqdd")
MAX_VALUES = 64
MAC_SIZE = 16
FLAG_MAC = 1
HELLO, INFO, READ, OUTPUT, INPUT, REFUSE, BYE = 1, 2, 3, 4, 5, 6, 7
KIND_NAMES = {HELLO: "HELLO", INFO: "INFO", READ: "READ", OUTPUT: "OUTPUT", INPUT: "INPUT",
              REFUSE: "REFUSE", BYE: "BYE"}
NO_SESSION, BUSY, KEY_REQUIRED, NO_KEY, BAD_MAC = 1, 2, 3, 4, 5
REFUSE_REASONS = {
    NO_SESSION: "the server no longer serves this connection (it ended, or the server "
                "restarted)",
    BUSY: "the server is serving another session",
    KEY_REQUIRED: "the server requires a key (--key-file) and the packet had no MAC",
    NO_KEY: "the server has no key, the packet carried a MAC (give both sides the same "
            "--key-file, or neither)",
    BAD_MAC: "the packet's MAC is wrong under the server's key (the two --key-file "
             "differ)",
}
_SEQ_MOD = 1 << 32
_U64 = 1 << 64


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
    session: int = 0
    nonce: int = 0
    signed: bool = False
    """The packet carries a MAC."""
    authentic: bool = False
    """The MAC is there and right under the key handed to :func:`decode`."""


def _mac(key: bytes, data: bytes) -> bytes:
    return hmac.new(key, data, hashlib.sha256).digest()[:MAC_SIZE]


def encode(kind: int, seq: int, values=(), index: int = -1, stamp: float = 0.0,
           age: float = 0.0, session: int = 0, nonce: int = 0,
           key: bytes | None = None) -> bytes:
    """Bytes of one packet (with a MAC if ``key``); ``seq`` is taken modulo 2**32."""
    vals = np.asarray(values, dtype="<f8").ravel()
    if kind not in KIND_NAMES:
        raise PacketError(f"unknown packet kind {kind}")
    if vals.size > MAX_VALUES:
        raise PacketError(f"{vals.size} values exceed the limit of {MAX_VALUES}")
    data = HEADER.pack(MAGIC, VERSION, kind, FLAG_MAC if key else 0, vals.size,
                       seq % _SEQ_MOD, session % _U64, nonce % _U64, int(index),
                       float(stamp), float(age)) + vals.tobytes()
    return data + _mac(key, data) if key else data


def decode(data: bytes, key: bytes | None = None) -> Packet:
    """Parse one datagram; raise :class:`PacketError` naming what is wrong.

    With ``key``, :attr:`Packet.authentic` says whether its MAC is right; a packet whose
    MAC is wrong or missing is returned all the same (the caller refuses it and counts).
    """
    if len(data) < HEADER.size:
        raise PacketError(f"{len(data)} bytes is shorter than the {HEADER.size}-byte header")
    (magic, version, kind, flags, n, seq, session, nonce, index, stamp,
     age) = HEADER.unpack_from(data)
    if magic != MAGIC:
        raise PacketError(f"bad magic {magic!r} (expected {MAGIC!r})")
    if version != VERSION:
        raise PacketError(f"packet version {version}, this side speaks version {VERSION}")
    if kind not in KIND_NAMES:
        raise PacketError(f"unknown packet kind {kind}")
    if flags & ~FLAG_MAC:
        raise PacketError(f"unknown flags {flags:#04x}")
    if n > MAX_VALUES:
        raise PacketError(f"declares {n} values, more than {MAX_VALUES}")
    signed = bool(flags & FLAG_MAC)
    size = HEADER.size + 8 * n + (MAC_SIZE if signed else 0)
    if len(data) != size:
        raise PacketError(f"{len(data)} bytes, but a header declaring {n} values"
                          f"{' and a MAC' if signed else ''} means {size}")
    authentic = bool(signed and key and hmac.compare_digest(
        _mac(key, data[:-MAC_SIZE]), data[-MAC_SIZE:]))
    values = struct.unpack_from(f"<{n}d", data, HEADER.size) if n else ()
    return Packet(kind, seq, index, stamp, age, values, session, nonce, signed, authentic)


def seq_ahead(a: int, b: int) -> int:
    """How far ``a`` is ahead of ``b`` in uint32 serial-number arithmetic (RFC 1982):
    in ``[0, 2**32)``; 0 is the same number, more than ``2**31`` is behind."""
    return (a - b) % _SEQ_MOD
