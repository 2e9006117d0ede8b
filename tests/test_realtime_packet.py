"""The UDP packet format: round trip, and clean rejection of malformed datagrams."""

import struct

import numpy as np
import pytest

from umodel.realtime import packet as pk


def test_round_trip_keeps_every_field():
    data = pk.encode(pk.OUTPUT, 7, [1.5, -2.0, np.nan], index=42, stamp=3.25, age=1e-4)
    assert len(data) == pk.HEADER.size + 3 * 8  # fixed layout: 36-byte header + 8 n
    p = pk.decode(data)
    assert (p.kind, p.seq, p.index, p.stamp, p.age) == (pk.OUTPUT, 7, 42, 3.25, 1e-4)
    assert p.values[:2] == (1.5, -2.0) and np.isnan(p.values[2])


def test_header_layout_is_little_endian_and_versioned():
    data = pk.encode(pk.READ, 0x01020304)
    assert data[:4] == b"UMRT" and data[4] == pk.VERSION and data[5] == pk.READ
    assert data[8:12] == bytes([4, 3, 2, 1])


def test_sequence_wraps_modulo_2_32():
    assert pk.decode(pk.encode(pk.READ, 2 ** 32 + 5)).seq == 5
    assert pk.seq_newer(3, 2 ** 32 - 2) and not pk.seq_newer(2 ** 32 - 2, 3)


@pytest.mark.parametrize("data, word", [
    (b"", "shorter"),
    (b"UMRT" + bytes(10), "shorter"),
    (b"XXXX" + pk.encode(pk.READ, 1)[4:], "magic"),
    (pk.encode(pk.READ, 1)[:4] + bytes([2]) + pk.encode(pk.READ, 1)[5:], "version"),
    (pk.encode(pk.READ, 1)[:5] + bytes([99]) + pk.encode(pk.READ, 1)[6:], "kind"),
    (pk.encode(pk.OUTPUT, 1, [1.0, 2.0])[:-8], "declaring 2 values"),
    (pk.encode(pk.OUTPUT, 1, [1.0]) + b"\x00", "declaring 1 values"),
    (pk.HEADER.pack(b"UMRT", 1, pk.OUTPUT, 65, 1, 0, 0.0, 0.0) + bytes(65 * 8), "more than"),
])
def test_malformed_datagrams_are_rejected_with_a_reason(data, word):
    with pytest.raises(pk.PacketError, match=word):
        pk.decode(data)


def test_encode_refuses_too_many_values():
    with pytest.raises(pk.PacketError):
        pk.encode(pk.INPUT, 1, np.zeros(pk.MAX_VALUES + 1))


def test_header_size_is_what_the_docs_say():
    assert pk.HEADER.size == 36 == struct.calcsize("<4sBBHIqdd")


def test_udp_client_ignores_garbage_and_old_replies():
    import socket
    import threading

    from umodel.realtime import HardwareSpec, UDPHardware
    srv = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    srv.bind(("127.0.0.1", 0))
    srv.settimeout(5)

    def serve():
        for _ in range(2):
            data, addr = srv.recvfrom(2048)
            req = pk.decode(data)
            if req.kind == pk.HELLO:
                srv.sendto(pk.encode(pk.INFO, req.seq, [1, 1, 100.0, 0.0, 1.0]), addr)
            else:
                srv.sendto(b"junk", addr)
                srv.sendto(pk.encode(pk.OUTPUT, req.seq - 1, [9.0], index=1), addr)
                srv.sendto(pk.encode(pk.OUTPUT, req.seq, [1.0, 2.0], index=2), addr)
                srv.sendto(pk.encode(pk.OUTPUT, req.seq, [0.5], index=3, age=1e-3), addr)
    t = threading.Thread(target=serve, daemon=True)
    t.start()
    hw = UDPHardware(f"udp://127.0.0.1:{srv.getsockname()[1]}",
                     HardwareSpec(1, 1, [0.0], [1.0], [0.0]))
    try:
        hw.open()
        r = hw.read(2.0)
    finally:
        hw.is_open = False
        hw._close()
        srv.close()
    # junk and the 2-value reply are malformed, the older seq is late; the good one wins
    assert r is not None and r.y.tolist() == [0.5] and r.index == 3 and r.age == 1e-3
    assert hw.malformed == 2 and hw.late == 1
