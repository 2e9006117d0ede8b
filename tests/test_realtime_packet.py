"""The UDP packet format: round trip, and clean rejection of malformed datagrams."""

import struct

import numpy as np
import pytest

from umodel.realtime import packet as pk


KEY = b"k" * 32


def test_round_trip_keeps_every_field():
    data = pk.encode(pk.OUTPUT, 7, [1.5, -2.0, np.nan], index=42, stamp=3.25, age=1e-4,
                     session=2 ** 64 - 1, nonce=12345)
    assert len(data) == pk.HEADER.size + 3 * 8  # fixed layout: 52-byte header + 8 n
    p = pk.decode(data)
    assert (p.kind, p.seq, p.index, p.stamp, p.age) == (pk.OUTPUT, 7, 42, 3.25, 1e-4)
    assert (p.session, p.nonce, p.signed, p.authentic) == (2 ** 64 - 1, 12345, False, False)
    assert p.values[:2] == (1.5, -2.0) and np.isnan(p.values[2])


def test_header_layout_is_little_endian_and_versioned():
    data = pk.encode(pk.READ, 0x01020304, session=0x1122334455667788, nonce=9)
    assert data[:4] == b"UMRT" and data[4] == pk.VERSION == 2 and data[5] == pk.READ
    assert data[6] == 0 and data[7] == 0                 # flags (no MAC), n
    assert data[8:12] == bytes([4, 3, 2, 1])
    assert data[12:20] == bytes.fromhex("8877665544332211")
    assert data[20:28] == (9).to_bytes(8, "little")


def test_sequence_wraps_modulo_2_32():
    assert pk.decode(pk.encode(pk.READ, 2 ** 32 + 5)).seq == 5
    assert pk.seq_ahead(3, 2 ** 32 - 2) == 5          # 3 is 5 after 2**32 - 2
    assert pk.seq_ahead(2 ** 32 - 2, 3) == 2 ** 32 - 5  # ... and far "ahead" the other way
    assert pk.seq_ahead(2 ** 31 - 1, 0) == 2 ** 31 - 1


def test_the_mac_is_hmac_sha256_truncated_to_16_bytes():
    import hashlib
    import hmac
    data = pk.encode(pk.INPUT, 3, [0.25, 0.5], session=77, nonce=88, key=KEY)
    body, mac = data[:-16], data[-16:]
    assert len(data) == pk.HEADER.size + 2 * 8 + pk.MAC_SIZE and data[6] == 1
    assert mac == hmac.new(KEY, body, hashlib.sha256).digest()[:16]   # RFC 2104 HMAC
    p = pk.decode(data, KEY)
    assert p.signed and p.authentic and p.values == (0.25, 0.5)


def test_a_wrong_key_a_changed_byte_or_a_missing_mac_is_not_authentic():
    data = pk.encode(pk.INPUT, 3, [0.25, 0.5], session=77, nonce=88, key=KEY)
    assert not pk.decode(data, b"x" * 32).authentic
    for i in (5, 9, 14, 30, 55, len(data) - 1):       # kind, seq, session, index, value, mac
        bad = bytearray(data)
        bad[i] ^= 0x01
        try:
            assert not pk.decode(bytes(bad), KEY).authentic
        except pk.PacketError:
            pass                                      # or not even a packet
    plain = pk.encode(pk.INPUT, 3, [0.25, 0.5], session=77, nonce=88)
    p = pk.decode(plain, KEY)
    assert not p.signed and not p.authentic
    assert pk.decode(data).signed and not pk.decode(data).authentic  # no key: not checked


_V1_READ = struct.pack("<4sBBHIqdd", b"UMRT", 1, 3, 0, 1, -1, 0.0, 0.0)


@pytest.mark.parametrize("data, word", [
    (b"", "shorter"),
    (b"UMRT" + bytes(10), "shorter"),
    (b"XXXX" + pk.encode(pk.READ, 1)[4:], "magic"),
    (_V1_READ + bytes(16), "version 1"),              # the previous format, padded
    (pk.encode(pk.READ, 1)[:5] + bytes([99]) + pk.encode(pk.READ, 1)[6:], "kind"),
    (pk.encode(pk.READ, 1)[:6] + bytes([2]) + pk.encode(pk.READ, 1)[7:], "flags"),
    (pk.encode(pk.OUTPUT, 1, [1.0, 2.0])[:-8], "declaring 2 values"),
    (pk.encode(pk.OUTPUT, 1, [1.0]) + b"\x00", "declaring 1 values"),
    (pk.encode(pk.OUTPUT, 1, [1.0], key=KEY)[:-1], "and a MAC"),
    (pk.HEADER.pack(b"UMRT", 2, pk.OUTPUT, 0, 65, 1, 0, 0, 0, 0.0, 0.0) + bytes(65 * 8),
     "more than"),
])
def test_malformed_datagrams_are_rejected_with_a_reason(data, word):
    with pytest.raises(pk.PacketError, match=word):
        pk.decode(data)


def test_encode_refuses_too_many_values():
    with pytest.raises(pk.PacketError):
        pk.encode(pk.INPUT, 1, np.zeros(pk.MAX_VALUES + 1))


def test_header_size_is_what_the_docs_say():
    assert pk.HEADER.size == 52 == struct.calcsize("<4sBBBBIQQqdd")


def test_udp_client_ignores_garbage_and_old_replies():
    import socket
    import threading

    from umodel.realtime import HardwareSpec, UDPHardware
    srv = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    srv.bind(("127.0.0.1", 0))
    srv.settimeout(30)

    def serve():
        for _ in range(2):
            data, addr = srv.recvfrom(2048)
            req = pk.decode(data)
            if req.kind == pk.HELLO:
                srv.sendto(pk.encode(pk.INFO, req.seq, [1, 1, 100.0, 0.0, 1.0], session=5,
                                     nonce=req.nonce), addr)
            else:
                s, n = req.session, req.nonce
                srv.sendto(b"junk", addr)
                srv.sendto(pk.encode(pk.OUTPUT, req.seq - 1, [9.0, 0, 0, 0], index=1,
                                     session=s, nonce=n), addr)
                srv.sendto(pk.encode(pk.OUTPUT, req.seq, [1.0, 2.0, 0, 0, 0], index=2,
                                     session=s, nonce=n), addr)
                srv.sendto(pk.encode(pk.OUTPUT, req.seq, [7.0, 0, 0, 0], index=2,
                                     session=s + 1, nonce=n), addr)     # not our session
                srv.sendto(pk.encode(pk.OUTPUT, req.seq, [0.5, 4, 1, 9], index=3, age=1e-3,
                                     session=s, nonce=n), addr)
    t = threading.Thread(target=serve, daemon=True)
    t.start()
    hw = UDPHardware(f"udp://127.0.0.1:{srv.getsockname()[1]}",
                     HardwareSpec(1, 1, [0.0], [1.0], [0.0]))
    try:
        hw.open()
        r = hw.read(20.0)
    finally:
        hw.is_open = False
        hw._close()
        srv.close()
    # junk, the 2-value reply and the other session's are malformed, the older seq is
    # late; the good one wins, with the server's counters of the session
    assert hw.session == 5
    assert r is not None and r.y.tolist() == [0.5] and r.index == 3 and r.age == 1e-3
    assert hw.malformed == 3 and hw.late == 1
    assert (hw.inputs_accepted, hw.rejected_inputs, hw.server_refused) == (4, 1, 9)
