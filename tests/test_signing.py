"""MAVLink 2 signing on the link, and the pymavlink 2.4.50 timestamp lockout defended against."""

from __future__ import annotations

import hashlib
import json
import random
import struct
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from mission.mavlink.endpoint import Endpoint
from mission.mavlink.signing import DefendedMAVLink, SigningError, signing_key
from tools.run import free_udp_port

KEY = signing_key(passphrase="harbour boat")


def _sender(key: bytes | None, sysid: int = 1) -> mavlink2.MAVLink:
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
    return mav


def _receiver(cls: type, key: bytes) -> mavlink2.MAVLink:
    mav = cls(None, srcSystem=255, srcComponent=191)
    mav.robust_parsing = True
    mav.signing.secret_key = key
    mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
    return mav


def _heartbeat(mav: mavlink2.MAVLink) -> bytes:
    return bytes(mav.heartbeat_encode(11, 0, 0, 0, 4).pack(mav))


def _accepted(rx: mavlink2.MAVLink, packet: bytes) -> bool:
    msgs = rx.parse_buffer(packet) or []
    return any(m.get_type() == "HEARTBEAT" for m in msgs)


def _forged_future(genuine: bytes) -> bytes:
    """A copy of a genuine signed packet with its timestamp set far ahead and a garbage signature."""
    forged = bytearray(genuine)
    forged[-12:-6] = struct.pack("<IH", 0xFFFFFFFF, 0x7FFF)  # timestamp ~ 2^47 (10 us units)
    forged[-6:] = b"\x00" * 6
    return bytes(forged)


def test_key_from_passphrase_is_sha256_as_mavproxy_does() -> None:
    assert KEY == hashlib.sha256(b"harbour boat").digest() and len(KEY) == 32


def test_key_from_a_file(tmp_path: Path) -> None:
    raw, hexed, bad = tmp_path / "raw.key", tmp_path / "hex.key", tmp_path / "bad.key"
    raw.write_bytes(KEY)
    hexed.write_text(KEY.hex() + "\n")
    bad.write_text("not a key")
    assert signing_key(key_file=raw) == KEY == signing_key(key_file=hexed)
    with pytest.raises(SigningError, match=r"bad\.key: a key file holds 32 raw bytes or 64 hex digits"):
        signing_key(key_file=bad)
    with pytest.raises(SigningError, match="cannot read the key"):
        signing_key(key_file=tmp_path / "missing.key")
    with pytest.raises(SigningError, match="either a passphrase or a key file"):
        signing_key()


def test_signed_accepted_unsigned_and_wrongly_signed_rejected() -> None:
    rx = _receiver(DefendedMAVLink, KEY)
    assert _accepted(rx, _heartbeat(_sender(KEY)))
    assert not _accepted(rx, _heartbeat(_sender(None, sysid=2)))  # unsigned
    assert not _accepted(rx, _heartbeat(_sender(signing_key(passphrase="wrong"), sysid=3)))  # wrong key


def test_replayed_packet_is_rejected() -> None:
    rx = _receiver(DefendedMAVLink, KEY)
    packet = _heartbeat(_sender(KEY))
    assert _accepted(rx, packet)
    assert not _accepted(rx, packet)  # the same timestamp again


def test_the_lockout_attack_works_on_stock_pymavlink() -> None:
    """The defect being defended against (pymavlink 2.4.50): one forged packet locks out the sender."""
    tx = _sender(KEY)
    rx = _receiver(mavlink2.MAVLink, KEY)
    first = _heartbeat(tx)
    assert _accepted(rx, first)
    assert not _accepted(rx, _forged_future(_heartbeat(tx)))  # the forgery itself is rejected...
    assert not _accepted(rx, _heartbeat(tx))  # ...but the genuine sender is now locked out


def test_the_lockout_attack_fails_on_the_defended_link() -> None:
    tx = _sender(KEY)
    rx = _receiver(DefendedMAVLink, KEY)
    assert _accepted(rx, _heartbeat(tx))
    for _ in range(5):
        assert not _accepted(rx, _forged_future(_heartbeat(tx)))
    assert all(_accepted(rx, _heartbeat(tx)) for _ in range(5))  # the genuine sender goes on


def test_signing_over_udp_between_endpoints() -> None:
    port = free_udp_port()
    rx = Endpoint(f"udpin:127.0.0.1:{port}", 255, 191)
    tx = Endpoint(f"udpout:127.0.0.1:{port}", 1, 1)
    stranger = Endpoint(f"udpout:127.0.0.1:{port}", 7, 1)
    try:
        rx.enable_signing(KEY)
        tx.enable_signing(KEY)

        def received(seconds: float = 0.3) -> list:
            out, deadline = [], time.monotonic() + seconds
            while time.monotonic() < deadline:
                rx.wait(0.05)
                out += rx.receive()
            return out

        tx.send(tx.mav.heartbeat_encode(11, 0, 0, 0, 4))
        stranger.send(stranger.mav.heartbeat_encode(11, 0, 0, 0, 4))  # unsigned
        got = received()
        assert {m.get_srcSystem() for m in got} == {1}
        assert rx.bad_signature >= 1 and rx.rejected == 0  # counted as what it is: a signing failure
        with pytest.raises(SigningError, match="32 bytes"):
            rx.enable_signing(b"short")
    finally:
        for e in (rx, tx, stranger):
            e.close()


def test_a_keyless_listener_says_the_peer_signs_only_for_the_peers_signed_packets() -> None:
    """Garbage, and signed packets from someone else, are not the vehicle signing (random garbage
    on a key-less link printed "the other end signs its packets")."""
    from autopilot.mavlink_io import AutopilotLink

    port = free_udp_port()
    rx = AutopilotLink(f"udpin:127.0.0.1:{port}")
    tx = Endpoint(f"udpout:127.0.0.1:{port}", 1, 1)
    stranger = Endpoint(f"udpout:127.0.0.1:{port}", 77, 1)
    try:
        def pump(seconds: float = 0.3) -> None:
            deadline = time.monotonic() + seconds
            while time.monotonic() < deadline:
                rx.wait(0.05)
                rx.receive()

        tx.send(tx.mav.heartbeat_encode(11, 0, 0, 0, 4))  # the vehicle, unsigned
        pump()
        signed = _sender(KEY, sysid=77)
        rng = random.Random(3)
        for _ in range(200):
            stranger.conn.write(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300))))
            stranger.conn.write(_heartbeat(signed))  # well formed, signed, not the vehicle
        pump()
        assert not rx.peer_signs and "signs its packets" not in rx.dropped_text()
        tx.mav.signing.secret_key, tx.mav.signing.sign_outgoing = KEY, True
        tx.mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
        tx.send(tx.mav.heartbeat_encode(11, 0, 0, 0, 4))  # now the vehicle signs
        pump()
        assert not rx.peer_signs  # one could be random bytes that passed a CRC: three from one sender say it
        for _ in range(2):
            tx.send(tx.mav.heartbeat_encode(11, 0, 0, 0, 4))
        pump()
        assert rx.peer_signs and "the other end signs its packets but this one has no key" in rx.dropped_text()
    finally:
        for e in (rx, tx, stranger):
            e.close()


# ------------------------------------------------------------------ end to end: both processes signed


def _signed_pair(spawn, tmp_path: Path, ap_signing: list[str], before_sitl=None):
    from conftest import NEAR, log_of

    port = free_udp_port()
    ap = spawn("autopilot.cli", str(NEAR), "--rerun", "off", "--lockstep", "--duration", "3",
               "--connect-timeout", "8", "--link", f"udpin:127.0.0.1:{port}", *ap_signing, name="autopilot")
    deadline = time.monotonic() + 10
    while "waiting for the vehicle's heartbeat" not in log_of(ap):  # its port is bound
        assert time.monotonic() < deadline and ap.poll() is None, log_of(ap)
        time.sleep(0.02)
    if before_sitl is not None:
        before_sitl(port)
    sitl = spawn("sitl.cli", str(NEAR), "--rerun", "off", "--lockstep", "--gcs", "none", "--exit-on-disarm",
                 "--link", f"udpout:127.0.0.1:{port}", "--signing-passphrase-env", "ASV_TEST_KEY", name="sitl")
    return ap, sitl


@pytest.mark.slow
def test_a_signed_pair_runs(spawn, tmp_path: Path, monkeypatch) -> None:
    from conftest import log_of

    monkeypatch.setenv("ASV_TEST_KEY", "harbour boat")
    ap, sitl = _signed_pair(spawn, tmp_path, ["--signing-passphrase-env", "ASV_TEST_KEY"])
    assert ap.wait(30) == 0, log_of(ap)
    assert sitl.wait(10) == 0, log_of(sitl)
    assert "asv-sitl: armed" in log_of(sitl) and "0 malformed datagrams dropped" in log_of(sitl)


@pytest.mark.slow
@pytest.mark.parametrize("ap_signing", [[], ["--signing-passphrase", "wrong boat"]], ids=["unsigned", "wrong-key"])
def test_the_signed_boat_ignores_an_autopilot_without_its_key(spawn, tmp_path: Path, monkeypatch, ap_signing) -> None:
    from conftest import log_of

    monkeypatch.setenv("ASV_TEST_KEY", "harbour boat")
    ap, sitl = _signed_pair(spawn, tmp_path, ap_signing)
    code = ap.wait(30)
    text = log_of(ap)
    if ap_signing:  # a wrong key: the boat's packets are rejected too, so not even its heartbeat is seen
        assert code == 4 and "no vehicle heartbeat within" in text, text
        assert "packets with a missing or wrong signature dropped (signing is on: is the key the same" in text
    else:  # a key-less receiver takes signed packets unchecked (docs/design.md §5): it sees the boat, cannot arm it
        assert code == 4 and "no answer to arm after 5 tries" in text, text
        assert "the other end signs its packets but this one has no key" in text, text
    sitl.send_signal(15)
    sitl.wait(5)
    assert "armed" not in log_of(sitl).replace("disarmed", "")


@pytest.mark.slow
def test_a_forged_future_timestamp_does_not_lock_the_boat_out(spawn, tmp_path: Path, monkeypatch) -> None:
    """Before the boat speaks, an attacker without the key sends the autopilot a packet in the boat's
    name (sysid 1, component 1, link 0) stamped far in the future. On stock pymavlink 2.4.50 that
    would lock the boat's genuine stream out for good (test_the_lockout_attack_works_on_stock_pymavlink)."""
    import socket

    from conftest import log_of

    monkeypatch.setenv("ASV_TEST_KEY", "harbour boat")

    def attack(port: int) -> None:
        forger = _sender(signing_key(passphrase="not the key"))
        packet = _forged_future(_heartbeat(forger))
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            for _ in range(3):
                s.sendto(packet, ("127.0.0.1", port))

    ap, sitl = _signed_pair(spawn, tmp_path, ["--signing-passphrase-env", "ASV_TEST_KEY"], before_sitl=attack)
    assert ap.wait(30) == 0, log_of(ap)
    assert sitl.wait(10) == 0
    assert "0 malformed datagrams dropped, 3 packets with a missing or wrong signature dropped" in log_of(ap)


# ------------------------------------------------------------------ signing per vehicle, on the wall clock


def _stamp(packet: bytes) -> int:
    lo, hi = struct.unpack("<IH", packet[-12:-6])
    return lo + (hi << 32)


def test_signing_timestamps_follow_the_wall_clock() -> None:
    """pymavlink counts one per packet from the start, so a sender's stamps fell 40 s behind in a run and a
    restarted sender's first packets looked like replays; here each packet is stamped with the wall clock."""
    port = free_udp_port()
    rx = Endpoint(f"udpin:127.0.0.1:{port}", 255, 191)
    tx = Endpoint(f"udpout:127.0.0.1:{port}", 1, 1)
    try:
        tx.enable_signing(KEY)
        tx.send(tx.mav.heartbeat_encode(11, 0, 0, 0, 4))
        time.sleep(0.5)
        tx.send(tx.mav.heartbeat_encode(11, 0, 0, 0, 4))
        deadline, got = time.monotonic() + 2.0, []
        while len(got) < 2 and time.monotonic() < deadline:
            rx.wait(0.05)
            got += [m for m in rx.receive() if m.get_type() == "HEARTBEAT"]
        first, second = (_stamp(bytes(m.get_msgbuf())) for m in got[:2])
        assert second - first >= 0.4e5  # 10 us units: the half second between them
        assert abs(second - (time.time() - 1420070400) * 1e5) < 2e5  # within 2 s of the wall clock
    finally:
        rx.close()
        tx.close()


def test_a_packet_accepted_on_one_link_is_a_replay_on_another(tmp_path: Path) -> None:
    """Signing state is the process's, not the link's: the autopilot's packets to the vehicle, replayed into
    the vehicle's ground-station link, are refused there."""
    from mission.mavlink.signing import SigningStore

    SigningStore._by_key.pop(KEY, None)
    a, b = (Endpoint(f"udpin:127.0.0.1:{free_udp_port()}", 1, 1) for _ in range(2))
    try:
        a.enable_signing(KEY, 0, state=tmp_path / "state.json")
        b.enable_signing(KEY, 1, state=tmp_path / "state.json")
        packet = _heartbeat(_sender(KEY, sysid=255))
        assert _accepted(a.mav, packet)
        assert not _accepted(b.mav, packet)
    finally:
        a.close()
        b.close()
        SigningStore._by_key.pop(KEY, None)


@pytest.mark.slow
def test_a_capture_replayed_into_a_restarted_vehicle_is_refused(spawn, tmp_path: Path, monkeypatch) -> None:
    """A signed lockstep run is captured (everything the autopilot sent); the vehicle is started again with the
    same key and the capture replayed into it seconds later. Before, a capture under a minute old armed it
    (a new stream may start a minute behind); the newest accepted timestamps now survive the restart."""
    from conftest import NEAR, log_of

    from tools.harness.relay import Relay

    monkeypatch.setenv("ASV_TEST_KEY", "harbour boat")
    signed = ["--signing-passphrase-env", "ASV_TEST_KEY"]
    ap_port, relay_port = free_udp_port(), free_udp_port()
    relay = Relay(relay_port, ap_port, capture=True)
    try:
        ap = spawn("autopilot.cli", str(NEAR), "--rerun", "off", "--lockstep", "--duration", "3", "--link",
                   f"udpin:127.0.0.1:{ap_port}", *signed, name="autopilot")
        time.sleep(0.3)
        sitl = spawn("sitl.cli", str(NEAR), "--rerun", "off", "--lockstep", "--gcs", "none", "--exit-on-disarm",
                     "--link", f"udpout:127.0.0.1:{relay_port}", *signed, name="sitl")
        assert ap.wait(30) == 0, log_of(ap)
        assert sitl.wait(10) == 0, log_of(sitl)
    finally:
        relay.close()
    capture = relay.captured or []
    assert len(capture) > 100 and "asv-sitl: armed" in log_of(sitl)
    port = free_udp_port()
    listener = Endpoint(f"udpin:127.0.0.1:{port}", 255, 191)
    again = spawn("sitl.cli", str(NEAR), "--rerun", "off", "--realtime", "--gcs", "none", "--link",
                  f"udpout:127.0.0.1:{port}", "--truth", str(tmp_path / "truth.csv"), *signed, name="sitl-again")
    try:
        deadline = time.monotonic() + 20
        while listener.peer is None and time.monotonic() < deadline:
            listener.wait(0.05)
            listener.receive()
        assert listener.peer is not None, log_of(again)
        for packet in capture:
            listener.conn.port.sendto(packet, listener.peer)
            time.sleep(0.001)
        time.sleep(0.5)
    finally:
        again.send_signal(15)
        again.wait(10)
        listener.close()
    log = log_of(again)
    assert "asv-sitl: armed" not in log, log
    assert "packets with a missing or wrong signature dropped" in log, log


def _save_often(path: str, sysid: int, n: int) -> None:
    from mission.mavlink.signing import SigningStore

    store = SigningStore(Path(path))
    for k in range(1, n + 1):
        store.streams[(0, sysid, 1)] = k
        store.save()


def test_two_processes_saving_one_keys_timestamps_lose_none(tmp_path: Path) -> None:
    """The autopilot and its SITL share a key, so a file: saved at once, unlocked, the later write dropped the
    other's newest stamps (5 of 5 trials of this lost some), and a replayed capture of that stretch armed a
    restarted vehicle (seen in the clean-clone suite under load)."""
    import multiprocessing

    path = tmp_path / "signing.json"
    workers = [multiprocessing.get_context("fork").Process(target=_save_often, args=(str(path), sysid, 300))
               for sysid in (1, 2)]
    for w in workers:
        w.start()
    for w in workers:
        w.join(60)
    assert [w.exitcode for w in workers] == [0, 0]
    assert json.loads(path.read_text())["streams"] == {"0:1:1": 300, "0:2:1": 300}


def test_random_bytes_never_make_a_keyless_vehicle_say_the_other_end_signs() -> None:
    """After random-bytes datagrams the SITL's exit line said "the other end signs its packets but this one has
    no key": now and then random bytes pass a packet's CRC, flag and all. A keyless listener that takes anyone
    as its peer (the vehicle's ground-station side) says it only for three signed packets from one sender."""
    port = free_udp_port()
    rx = Endpoint(f"udpin:127.0.0.1:{port}", 1, 1)
    tx = Endpoint(f"udpout:127.0.0.1:{port}", 42, 190)
    try:
        rng = random.Random(7)
        for k in range(3000):
            flagged = bytes([0xFD, rng.randrange(256), 0x01]) + bytes(rng.randrange(256) for _ in range(60))
            tx.conn.write(flagged if k % 2 else bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300))))
            if k % 100 == 0:
                rx.wait(0.01)
                rx.receive()
        deadline = time.monotonic() + 0.5
        while time.monotonic() < deadline:
            rx.wait(0.05)
            rx.receive()
        assert not rx.peer_signs and "signs its packets" not in rx.dropped_text(), rx.dropped_text()
    finally:
        for e in (rx, tx):
            e.close()

