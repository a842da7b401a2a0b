"""MAVLink plumbing both processes share: the one place that opens pymavlink connections.

:class:`Endpoint` wraps a mavutil connection so that:

- it speaks MAVLink 2 without touching the environment: the connection's
  parser and packer are replaced by a
  ``pymavlink.dialects.v20.ardupilotmega.MAVLink`` object (ArduPilot's
  dialect, which includes common: ArduPilot's own messages decode instead
  of counting as malformed), and mavutil's receive
  path (which switches protocol versions by writing os.environ,
  docs/design.md §5) is never used;
- a UDP datagram that starts a packet is parsed on its own (a truncated
  packet before it is dropped and cannot corrupt it); one that does not
  start a packet continues the last one's tail, as a sender whose port is
  a byte stream may cut a packet across datagrams; on a stream (serial,
  TCP), where reads cut packets anywhere, the parser always carries a
  partial packet to the next read;
- malformed input is counted (``rejected``), never raised;
- the work is bounded: one ``receive`` parses for at most ``budget_s`` (the
  rest waits in the socket for the next call, so a flood cannot freeze the
  caller's loop and its failsafes), and a UDP datagram longer than
  ``MAX_DATAGRAM`` bytes is dropped unparsed (``oversize``);
- a listening UDP socket (udpin) replies to one peer only, not to every
  address it ever heard from (pymavlink's udpin adds each sender to its
  reply list for good: one stray heartbeat and the sender got every command):
  by default the sender of the last valid packet, and where a side knows
  whom it talks to (the autopilot: its vehicle), only that one;
- every packet both ways goes to a .tlog when one is given (mavutil's own
  logfile misses UDP reception);
- a UDP datagram's arrival is the kernel's receive time (SO_TIMESTAMPNS), not
  the time it was read: ``receive_timed``/``poll_timed`` say how long each
  waited in the socket (a process the machine stalled reads late, and a state
  read 30 ms after it arrived is 30 ms older than it looks).

The sides' own modules (autopilot/mavlink_io.py, sitl/mavlink_io.py)
translate messages to and from plain records; signing is
mission/mavlink/signing.py, the logs mission/mavlink/logs.py. Nothing else
imports pymavlink.
"""

from __future__ import annotations

import select
import socket
import struct
import sys
import time
from pathlib import Path

try:  # POSIX; elsewhere saves are not locked
    import fcntl
except ImportError:  # pragma: no cover
    fcntl = None  # type: ignore[assignment]

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from mission.mavlink.logs import TlogWriter, reset_parser
from mission.mavlink.protocol import Item
from mission.mavlink.signing import DefendedMAVLink, SigningError, SigningStore, signing_now

URL_PREFIXES = ("udpin:", "udpout:", "udp:", "tcp:", "tcpin:", "/dev/")
TCP_CONNECT_TRIES, TCP_RETRY_S = 5, 1.0  # a tcp: peer that is still starting gets this long
MAGIC = (mavlink2.PROTOCOL_MARKER_V2, mavlink2.PROTOCOL_MARKER_V1)
MAX_DATAGRAM = 8192  # [bytes] a MAVLink packet has at most 280; a byte-stream sender packs a few dozen at most
RECEIVE_BUDGET_S = 0.002  # [s] parsing work per receive() call; the rest waits in the socket
# Linux: each datagram's kernel receive time (asm-generic/socket.h; Python's socket module does not name it)
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35 if sys.platform.startswith("linux") else None)
TIMESPEC = struct.Struct("@ll")  # struct timespec (tv_sec, tv_nsec), as the kernel hands it in the cmsg
SIGNED_TO_SAY = 3  # signed packets from one sender, to this end without a key, before it says the peer signs
REPOINT_S = 0.5  # [s] udpin: the peer's address silent this long before another address may become the peer
UDP_MAX = 65535


SEVERITY = {"CRITICAL": mavlink2.MAV_SEVERITY_CRITICAL, "ERROR": mavlink2.MAV_SEVERITY_ERROR,
            "WARNING": mavlink2.MAV_SEVERITY_WARNING, "NOTICE": mavlink2.MAV_SEVERITY_NOTICE,
            "INFO": mavlink2.MAV_SEVERITY_INFO}
STATUSTEXT_CHARS = 50  # STATUSTEXT.text holds 50 characters; a longer text goes in chunks


class LinkError(OSError):
    """A link that cannot be opened (bad URL, port in use, no such device)."""


TIMESTAMP_SPACE = socket.CMSG_SPACE(TIMESPEC.size) if hasattr(socket, "CMSG_SPACE") else 0


def _stamp_arrivals(sock: socket.socket) -> bool:
    """Ask the kernel to stamp each datagram with its receive time (SO_TIMESTAMPNS); False where it cannot.

    Linux turns the receive stamps on for the whole machine when the first socket asks (net_enable_timestamp),
    and, where no socket had them, only from a deferred work item: a datagram that arrives before it runs has no
    stamp, and recvmsg then gives it the time it is read, so it looks as if it had not waited at all. Measured
    on this project's box, fresh processes opening an udpin and an udpout Endpoint and sending at once: the first
    datagram read 0.1 ms old instead of 300 ms in 3 of 30 (0 of 30 while another process held a stamped socket
    open), and tests/test_link_streams.py failed so in 5 of 8 runs of its file under xdist. So this returns only
    once the stamps are on (:func:`_stamps_live`)."""
    if SO_TIMESTAMPNS is None or not TIMESTAMP_SPACE or not hasattr(sock, "recvmsg"):
        return False
    try:
        sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
    except OSError:
        return False
    _stamps_live()
    return True


def _stamps_live(timeout_s: float = 0.5, gap_s: float = 0.002) -> bool:
    """Wait until the kernel stamps datagrams on arrival: a probe socket of its own, stamped, sends itself a
    byte, reads it ``gap_s`` later, and is done when the stamp says it waited (where the stamps were on already,
    the first probe: about 2 ms). False if they are not on within timeout_s (the link then works as before)."""
    try:
        probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    except OSError:
        return False
    try:
        probe.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        probe.bind(("127.0.0.1", 0))
        probe.settimeout(timeout_s)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            probe.sendto(b"\0", probe.getsockname())
            time.sleep(gap_s)
            _, anc, _, _ = probe.recvmsg(1, TIMESTAMP_SPACE)
            if _waited(anc) >= 0.5 * gap_s:
                return True
    except OSError:
        return False
    finally:
        probe.close()
    return False


def _waited(ancillary: list[tuple[int, int, bytes]]) -> float:
    """How long [s] a datagram waited in the socket: the wall clock now minus its kernel receive stamp (both
    CLOCK_REALTIME); 0 without a stamp, or if the clock stepped back."""
    for level, kind, data in ancillary:
        if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(data) >= TIMESPEC.size:
            sec, nsec = TIMESPEC.unpack_from(data)
            return max(0.0, (time.time_ns() - (sec * 1_000_000_000 + nsec)) * 1e-9)
    return 0.0



def _refuse_a_taken_port(url: str) -> None:
    """udpin: LinkError where another socket already listens on the port. pymavlink binds with SO_REUSEADDR, so a
    second asv-autopilot on the same port started too, and one SITL was armed and flown by each in turn; a bind
    without it fails on a port that is taken (by a socket with it or without)."""
    host, _, port = url.removeprefix("udpin:").rpartition(":")
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        probe.bind((host or "0.0.0.0", int(port)))
    except OSError as exc:
        raise LinkError(f"cannot open link {url!r}: UDP port {port} is in use (another asv-autopilot or ground "
                        f"station listens there?): {exc.strerror or exc}") from None
    except ValueError:
        return  # pymavlink names a malformed URL itself
    finally:
        probe.close()


class Endpoint:
    """One MAVLink 2 connection with per-datagram parsing and optional tlog."""

    def __init__(self, url: str, sysid: int, compid: int, tlog: TlogWriter | None = None) -> None:
        if not url.startswith(URL_PREFIXES):
            raise LinkError(f"unsupported link URL {url!r} (expected e.g. udpin:127.0.0.1:14540)")
        if url.startswith("udpin:"):
            _refuse_a_taken_port(url)
        conn = None
        tries = TCP_CONNECT_TRIES if url.startswith("tcp:") else 1
        for attempt in range(tries):
            try:  # retries=0: one connect per call, without pymavlink's "[Errno 111] ... sleeping" prints
                conn = mavutil.mavlink_connection(url, source_system=sysid, source_component=compid, retries=0)
                break
            except ConnectionRefusedError:
                if attempt == tries - 1:
                    raise LinkError(f"cannot open link {url!r}: connection refused {tries} times, "
                                    f"{TCP_RETRY_S:g} s apart: nothing listens there") from None
                time.sleep(TCP_RETRY_S)
            except (OSError, ValueError, IndexError) as exc:
                raise LinkError(f"cannot open link {url!r}: {exc}") from None
        conn.mav = DefendedMAVLink(conn, srcSystem=sysid, srcComponent=compid)
        conn.mav.robust_parsing = True
        conn.first_byte = False
        self.url = url
        self.conn = conn
        self.mav = conn.mav
        self.tlog = tlog
        self.datagrams = isinstance(conn, mavutil.mavudp)  # UDP: each read is one whole datagram
        self.listening = self.datagrams and conn.udp_server  # udpin: the reply address is learnt
        self.stamped = self.datagrams and not conn.broadcast and _stamp_arrivals(conn.port)
        self.peer: tuple[str, int] | None = None  # udpin: the one address replies go to
        self.peer_heard = -1e300  # udpin: when the peer's address was last heard from (time.monotonic)
        self.repoint_s = REPOINT_S  # udpin: how long the peer must be silent before another address becomes it
        self.exclusive = False  # udpin: nothing from another address counts while the peer is heard
        self.other_address = 0  # packets from another address than the peer's while it was heard, dropped (exclusive)
        self.budget_s = RECEIVE_BUDGET_S
        self.oversize = 0  # datagrams over MAX_DATAGRAM bytes, dropped unparsed
        self.rejected = 0  # malformed, truncated, corrupted or non-finite
        self.not_mavlink = 0  # datagrams that do not start as a MAVLink packet (ArduPilot SITL's boot text)
        self.bad_signature = 0  # unsigned or wrongly signed, while signing is on
        self._text_id = 0  # the id of the last chunked STATUSTEXT
        self.peer_signs = False  # signed packets arrived while this end has no key (so it cannot check them)
        self._signed_from: dict[tuple[int, int], int] = {}  # signed packets seen, by (sysid, compid)

    def enable_signing(self, key: bytes, link_id: int = 0, allow_unsigned: bool = False,
                       state: Path | None = None) -> None:
        """Sign what this link sends and accept only correctly signed packets (unless allow_unsigned).
        link_id tells this process's links apart in their signatures (one per link, as ArduPilot's channels);
        state: where the newest accepted timestamps are kept (default :func:`signing_state_path`)."""
        if len(key) != 32:
            raise SigningError(f"a signing key has 32 bytes, got {len(key)}")
        s = self.mav.signing
        s.secret_key = key
        s.sign_outgoing = True
        s.link_id = link_id
        s.timestamp = max(s.timestamp, signing_now())
        store = SigningStore.for_key(key, state)
        s.stream_timestamps = store.streams  # one table for every link of the process
        self.mav.signing_store = store
        s.allow_unsigned_callback = (lambda _mav, _msg_id: True) if allow_unsigned else None

    @property
    def signed(self) -> bool:
        """Only correctly signed packets get in (signing is on and unsigned ones are refused)."""
        s = self.mav.signing
        return s.secret_key is not None and s.allow_unsigned_callback is None

    def fileno(self) -> int:
        """The socket to wait on: a tcpin: link listens until its peer connects (pymavlink's port is None)."""
        port = self.conn.port if self.conn.port is not None else getattr(self.conn, "listen", None)
        return port.fileno()

    def close(self) -> None:
        store = getattr(self.mav, "signing_store", None)
        if store is not None:
            store.save()
        self.conn.close()

    def wait(self, timeout: float) -> bool:
        """Block up to timeout [s] for input; True if something arrived."""
        r, _, _ = select.select([self], [], [], max(0.0, timeout))
        return bool(r)

    def _is_peer(self, msg: mavlink2.MAVLink_message) -> bool:
        """udpin: may replies go to msg's sender? By default, to whoever sent the last valid packet."""
        return True

    def _repoint(self, addr: tuple[str, int], msg: mavlink2.MAVLink_message) -> bool:
        """Replies go to addr from now on, if msg may come from the peer and the peer's address has been silent
        for repoint_s (a rebooted vehicle, a new route): a packet anyone can forge must not take the peer's
        replies while the peer is there (measured: one spoofed heartbeat's port took the command stream)."""
        if not self._is_peer(msg):
            return False
        if self.peer is not None and time.monotonic() - self.peer_heard < self.repoint_s:
            return False
        self._adopt(addr)
        self.peer_heard = time.monotonic()
        return True

    def _signed_by_peer(self, msg: mavlink2.MAVLink_message) -> bool:
        """A valid MAVLink 2 packet with the signed flag, from the peer (not garbage that parsed by chance)."""
        buf = msg.get_msgbuf()
        return (buf[0] == mavlink2.PROTOCOL_MARKER_V2 and bool(buf[2] & mavlink2.MAVLINK_IFLAG_SIGNED)
                and len(buf) >= 25 and not msg.get_type().startswith("UNKNOWN")  # an unknown id has no CRC check
                and self._is_peer(msg))

    def _adopt(self, addr: tuple[str, int]) -> None:
        """Replies go to addr, and to nobody else."""
        self.peer = addr
        self.conn.clients = {addr}
        self.conn.clients_last_alive = {addr: time.time()}

    def _read(self) -> tuple[bytes, tuple[str, int] | None, float] | None:
        """One datagram (or stream chunk), its sender (udpin) and how long it waited to be read [s] (0 where the
        kernel does not say: a stream); None when there is nothing more to read."""
        if self.stamped:  # not mavudp.recv, which adds every sender to the reply list
            try:
                data, anc, _, addr = self.conn.port.recvmsg(UDP_MAX, TIMESTAMP_SPACE)
            except OSError:  # nothing waiting (EAGAIN), or a refused earlier send: nothing to read now
                return None
            if not data:
                return None
            return data, addr if self.listening else None, _waited(anc)
        if not self.listening:
            try:
                data = self.conn.recv()
            except OSError:
                return None
            return (data, None, 0.0) if data else None
        try:
            data, addr = self.conn.port.recvfrom(UDP_MAX)
        except OSError:
            return None
        return (data, addr, 0.0) if data else None

    def receive(self) -> list[mavlink2.MAVLink_message]:
        """Drain the socket for up to budget_s of work: the valid messages, in order (bad data counted and
        dropped); what is left waits in the socket for the next call."""
        return [msg for msg, _ in self.receive_timed()]

    def receive_timed(self) -> list[tuple[mavlink2.MAVLink_message, float]]:
        """As ``receive``, each message with how long [s] its datagram waited in the socket before this call
        read it (its arrival is the caller's clock now minus that)."""
        out: list[tuple[mavlink2.MAVLink_message, float]] = []
        mav = self.mav
        deadline = time.perf_counter() + self.budget_s
        while time.perf_counter() < deadline:
            got = self._read()
            if got is None:
                break
            data, addr, waited = got
            if self.datagrams:
                if len(data) > MAX_DATAGRAM:
                    self.oversize += 1
                    continue
                # A datagram that starts a packet drops any tail left by the last one (a truncated packet must
                # not corrupt the next); one that does not start a packet continues that tail, if there is one
                # (a sender whose serial port is a byte stream, as ArduPilot SITL's UDP port, may cut a packet
                # across two datagrams), and is otherwise not MAVLink at all. A stream (serial, TCP) is cut
                # anywhere, so there the parser always keeps the partial packet for the next read.
                partial = len(mav.buf) - mav.buf_index > 0
                if data[0] in MAGIC:
                    if partial:
                        self.rejected += 1  # the tail before was a truncated packet
                        reset_parser(mav)
                elif not partial:
                    self.not_mavlink += 1  # text, or another protocol: not a corrupted packet
                    continue
            try:
                msgs = mav.parse_buffer(data) or []
            except (mavlink2.MAVError, ValueError, TypeError, IndexError):
                msgs = []
                self.rejected += 1
                reset_parser(mav)
            for msg in msgs:
                if msg.get_type() == "BAD_DATA":
                    if "signature" in str(getattr(msg, "reason", "")):
                        self.bad_signature += 1
                    else:
                        self.rejected += 1
                    continue
                if addr is not None and addr != self.peer and not self._repoint(addr, msg):
                    if self.exclusive and self.peer is not None:
                        self.other_address += 1
                        continue  # another address while the peer is heard: a stranger, whatever ids it gives
                if addr is not None and addr == self.peer:
                    self.peer_heard = time.monotonic()
                if mav.signing.secret_key is None and self._signed_by_peer(msg):
                    # SIGNED_TO_SAY from one sender: random bytes pass a packet's CRC now and then (1 in 65,536
                    # candidates), with random ids, and said "the other end signs" where nothing was signed
                    who = (msg.get_srcSystem(), msg.get_srcComponent())
                    self._signed_from[who] = n = self._signed_from.get(who, 0) + 1
                    self.peer_signs = self.peer_signs or n >= SIGNED_TO_SAY
                if self.tlog is not None:
                    self.tlog.write(msg.get_msgbuf())
                out.append((msg, waited))
        return out

    def poll(self) -> list:
        """Drain the socket and translate: the side's records, in order (see ``_translate``)."""
        return [rec for rec, _ in self.poll_timed()]

    def poll_timed(self) -> list[tuple[object, float]]:
        """As ``poll``, each record with how long [s] its datagram waited in the socket (``receive_timed``)."""
        out = []
        for msg, waited in self.receive_timed():
            rec = self._translate(msg)
            if rec is not None:
                out.append((rec, waited))
        return out

    def _translate(self, msg: mavlink2.MAVLink_message) -> object | None:
        """A side's record for msg, or None to ignore it; the sides' links override this."""
        return msg

    def dropped_text(self) -> str:
        """What was dropped, in words, for the exit line; signing trouble is named as such."""
        text = f"{self.rejected} malformed datagrams dropped"
        if self.oversize:
            text += f", {self.oversize} datagrams over {MAX_DATAGRAM} bytes dropped unparsed"
        if self.not_mavlink:
            text += f", {self.not_mavlink} datagrams that were not MAVLink ignored (e.g. a boot console's text)"
        if self.bad_signature:
            text += (f", {self.bad_signature} packets with a missing or wrong signature dropped (signing is on: "
                     "is the key the same at both ends?)")
        store = getattr(self.mav, "signing_store", None)
        if store is not None and store.problem:
            text += f"; {store.problem}"
        if self.peer_signs:
            text += "; the other end signs its packets but this one has no key: give both the same key"
        if self.other_address:
            peer = f"{self.peer[0]}:{self.peer[1]}" if self.peer else "?"
            text += (f"; {self.other_address} packets from another address than the peer's ({peer}) dropped while "
                     "it was heard")
        return text

    def send_statustext(self, text: str, level: str = "INFO") -> None:
        """level: CRITICAL, ERROR, WARNING, NOTICE or INFO (MAV_SEVERITY). A text of over 50 characters goes in
        chunks of 50 with one id and chunk_seq 0, 1, ... (MAVLink 2, as ArduPilot sends them)."""
        severity = SEVERITY.get(level, mavlink2.MAV_SEVERITY_INFO)
        raw = text.encode("ascii", "replace")[:200]
        n = STATUSTEXT_CHARS
        if len(raw) <= n:
            self.send(self.mav.statustext_encode(severity, raw))
            return
        self._text_id = self._text_id % 65535 + 1
        for seq, i in enumerate(range(0, len(raw), n)):
            self.send(self.mav.statustext_encode(severity, raw[i:i + n], self._text_id, seq))
        if len(raw) % n == 0:
            self.send(self.mav.statustext_encode(severity, b"", self._text_id, seq + 1))  # ends the text

    # the mission protocol's messages (mission.mavlink.protocol.Outbox), for the vehicle's store, the
    # autopilot's client and a ground station alike: peer is the (sysid, compid) they go to
    def mission_count(self, peer: tuple[int, int], count: int, mission_type: int) -> None:
        self.send(self.mav.mission_count_encode(*peer, count, mission_type))

    def mission_request(self, peer: tuple[int, int], seq: int, mission_type: int) -> None:
        self.send(self.mav.mission_request_int_encode(*peer, seq, mission_type))

    def mission_item(self, peer: tuple[int, int], it: Item) -> None:
        self.send(self.mav.mission_item_int_encode(
            *peer, it.seq, it.frame, it.command, it.current, it.autocontinue, it.param1, it.param2, it.param3,
            it.param4, it.x, it.y, it.z, it.mission_type))

    def mission_ack(self, peer: tuple[int, int], result: int, mission_type: int) -> None:
        self.send(self.mav.mission_ack_encode(*peer, result, mission_type))

    def mission_request_list(self, peer: tuple[int, int], mission_type: int) -> None:
        self.send(self.mav.mission_request_list_encode(*peer, mission_type))

    def send_raw(self, raw: bytes) -> None:
        """A packet as given (another sender's, passed on as a router does); to the tlog too."""
        self.conn.write(raw)
        if self.tlog is not None:
            self.tlog.write(raw)

    def send(self, msg: mavlink2.MAVLink_message) -> None:
        s = self.mav.signing
        if s.sign_outgoing:  # the wall clock, not pymavlink's count of packets since the start
            s.timestamp = max(s.timestamp, signing_now())
        self.mav.send(msg)
        if self.tlog is not None:
            self.tlog.write(msg.get_msgbuf())
