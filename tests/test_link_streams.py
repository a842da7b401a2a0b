"""The shared MAVLink endpoint on streams and on datagrams: a packet cut across two reads (serial, TCP) is
kept, a datagram of text (ArduPilot SITL's boot console) is not counted as a corrupted packet, and
ArduPilot's own messages decode."""

from __future__ import annotations

import socket
import time

from mission.mavlink.endpoint import Endpoint
from tools.run import free_tcp_port, free_udp_port


def _collect(ep: Endpoint, seconds: float) -> list:
    out, deadline = [], time.monotonic() + seconds
    while time.monotonic() < deadline:
        ep.wait(0.05)
        out += ep.receive()
    return out


def test_a_packet_cut_across_two_reads_of_a_stream_is_kept() -> None:
    port = free_tcp_port()
    rx = Endpoint(f"tcpin:127.0.0.1:{port}", 255, 190)
    tx = socket.create_connection(("127.0.0.1", port))
    try:
        packer = Endpoint(f"udpout:127.0.0.1:{free_udp_port()}", 1, 1)  # only to pack a packet
        packet = bytes(packer.mav.heartbeat_encode(11, 3, 129, 0, 4).pack(packer.mav))
        packer.close()
        got = _collect(rx, 0.2)  # (accepts the connection)
        for _ in range(3):  # each packet in two writes, the reader between them
            tx.sendall(packet[:7])
            got += _collect(rx, 0.1)
            tx.sendall(packet[7:])
        got += _collect(rx, 0.3)
        assert [m.get_type() for m in got] == ["HEARTBEAT"] * 3 and rx.rejected == 0, (got, rx.rejected)
    finally:
        tx.close()
        rx.close()


def test_text_datagrams_are_not_counted_as_corrupted_and_ardupilot_messages_decode() -> None:
    port = free_udp_port()
    rx = Endpoint(f"udpin:127.0.0.1:{port}", 255, 190)
    tx = Endpoint(f"udpout:127.0.0.1:{port}", 1, 1)
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.sendto(b"Init Gyro", ("127.0.0.1", port))
            s.sendto(b"*", ("127.0.0.1", port))
        tx.send(tx.mav.ekf_status_report_encode(0x1FF, 0.1, 0.1, 0.1, 0.1, 0.1))  # ardupilotmega dialect
        got = _collect(rx, 0.3)
        assert [m.get_type() for m in got] == ["EKF_STATUS_REPORT"]
        assert rx.not_mavlink == 2 and rx.rejected == 0
        assert "2 datagrams that were not MAVLink ignored" in rx.dropped_text()
    finally:
        tx.close()
        rx.close()


def test_a_packet_cut_across_two_datagrams_is_kept_and_a_truncated_one_dropped() -> None:
    """ArduPilot SITL's UDP port is a byte stream: a packet may be cut across two datagrams. A continuation is
    joined; a datagram that starts a new packet drops a truncated tail instead of gluing it on."""
    port = free_udp_port()
    rx = Endpoint(f"udpin:127.0.0.1:{port}", 255, 190)
    tx = Endpoint(f"udpout:127.0.0.1:{port}", 1, 1)
    try:
        packet = bytes(tx.mav.heartbeat_encode(11, 3, 129, 0, 4).pack(tx.mav))
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.sendto(packet[:9], ("127.0.0.1", port))
            got = _collect(rx, 0.1)
            s.sendto(packet[9:], ("127.0.0.1", port))  # the rest: joined
            got += _collect(rx, 0.1)
            s.sendto(packet[:9], ("127.0.0.1", port))  # truncated, then a whole packet: the tail is dropped
            got += _collect(rx, 0.1)
            s.sendto(packet, ("127.0.0.1", port))
            got += _collect(rx, 0.2)
        assert [m.get_type() for m in got] == ["HEARTBEAT", "HEARTBEAT"], got
        assert rx.rejected == 1 and rx.not_mavlink == 0
    finally:
        tx.close()
        rx.close()


def test_a_datagram_read_late_says_how_long_it_waited_in_the_socket() -> None:
    """The kernel stamps each UDP datagram on arrival (SO_TIMESTAMPNS): a read 0.3 s after two heartbeats came
    says they waited about 0.3 and 0.2 s, both ways (udpin and udpout), so a stalled reader does not take an old
    state for a new one."""
    port = free_udp_port()
    rx = Endpoint(f"udpin:127.0.0.1:{port}", 255, 190)
    tx = Endpoint(f"udpout:127.0.0.1:{port}", 1, 1)
    try:
        assert rx.stamped and tx.stamped
        tx.send(tx.mav.heartbeat_encode(11, 3, 129, 0, 4))
        time.sleep(0.1)
        tx.send(tx.mav.heartbeat_encode(11, 3, 129, 0, 4))
        time.sleep(0.2)
        got = rx.receive_timed()
        assert [m.get_type() for m, _ in got] == ["HEARTBEAT", "HEARTBEAT"]
        (_, first), (_, second) = got
        assert 0.29 <= first and 0.19 <= second < first  # at least as long as it slept; a busy machine adds
        rx.send(rx.mav.heartbeat_encode(6, 8, 0, 0, 4))  # to the peer just learnt
        time.sleep(0.1)
        back = tx.receive_timed()
        assert [m.get_type() for m, _ in back] == ["HEARTBEAT"] and back[0][1] >= 0.09
    finally:
        rx.close()
        tx.close()
