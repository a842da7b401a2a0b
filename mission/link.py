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

The sides' own ``link.py`` modules translate messages to and from plain
records; nothing else imports pymavlink.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import select
import socket
import struct
import sys
import time
from pathlib import Path
from typing import ClassVar

try:  # POSIX; elsewhere saves are not locked
    import fcntl
except ImportError:  # pragma: no cover
    fcntl = None  # type: ignore[assignment]

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from mission.wire import TlogWriter

URL_PREFIXES = ("udpin:", "udpout:", "udp:", "tcp:", "tcpin:", "/dev/")
TCP_CONNECT_TRIES, TCP_RETRY_S = 5, 1.0  # a tcp: peer that is still starting gets this long
MAGIC = (mavlink2.PROTOCOL_MARKER_V2, mavlink2.PROTOCOL_MARKER_V1)
MAX_DATAGRAM = 8192  # [bytes] a MAVLink packet has at most 280; a byte-stream sender packs a few dozen at most
RECEIVE_BUDGET_S = 0.002  # [s] parsing work per receive() call; the rest waits in the socket
# Linux: each datagram's kernel receive time (asm-generic/socket.h; Python's socket module does not name it)
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35 if sys.platform.startswith("linux") else None)
TIMESPEC = struct.Struct("@ll")  # struct timespec (tv_sec, tv_nsec), as the kernel hands it in the cmsg
REPOINT_S = 0.5  # [s] udpin: the peer's address silent this long before another address may become the peer
UDP_MAX = 65535


SEVERITY = {"CRITICAL": mavlink2.MAV_SEVERITY_CRITICAL, "ERROR": mavlink2.MAV_SEVERITY_ERROR,
            "WARNING": mavlink2.MAV_SEVERITY_WARNING, "NOTICE": mavlink2.MAV_SEVERITY_NOTICE,
            "INFO": mavlink2.MAV_SEVERITY_INFO}
STATUSTEXT_CHARS = 50  # STATUSTEXT.text holds 50 characters; a longer text goes in chunks


class LinkError(OSError):
    """A link that cannot be opened (bad URL, port in use, no such device)."""


class SigningError(ValueError):
    """A signing key that cannot be used; the message names the file."""


SIGNING_EPOCH_S = 1420070400  # 2015-01-01T00:00:00Z: MAVLink 2 signing timestamps count 10 us from here
NEW_STREAM_SLACK = 6000 * 1000  # a new stream may start up to a minute behind our time (10 us units)
SIGNING_SAVE_S = 1.0  # [s] wall time between saves of the newest accepted timestamps


def signing_now() -> int:
    """The wall clock as a MAVLink 2 signing timestamp: 10 us units since 2015-01-01."""
    return int((time.time() - SIGNING_EPOCH_S) * 1e5)


def signing_state_path(key: bytes) -> Path:
    """Where the newest accepted timestamps of a key are kept between runs: $XDG_STATE_HOME (default
    ~/.local/state)/asv/signing-<first 16 hex digits of SHA-256 of the key>.json (the key itself is not in it)."""
    base = os.environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(base) / "asv" / f"signing-{hashlib.sha256(key).hexdigest()[:16]}.json"


class SigningStore:
    """The newest accepted timestamp of every signed stream (link id, sysid, compid), per key and per process:
    shared by every link of the process, so a packet accepted on one link is a replay on any other, and kept
    in a file (:func:`signing_state_path`) so that it survives a restart, as ArduPilot keeps its signing
    timestamp beside the key. A capture replayed into a freshly started process is then as old as it is.
    Saves merge with the file (the newest of each stream wins), so processes sharing a key may share it."""

    _by_key: ClassVar[dict[bytes, SigningStore]] = {}

    def __init__(self, path: Path | None) -> None:
        self.path = path
        self.streams: dict[tuple[int, int, int], int] = {}
        self.problem = ""  # why the file could not be read or written, once
        self.next_save = 0.0
        if path is not None:
            self.streams.update(self._read())

    @classmethod
    def for_key(cls, key: bytes, path: Path | None = None) -> SigningStore:
        store = cls._by_key.get(key)
        if store is None:
            store = cls._by_key[key] = cls(path if path is not None else signing_state_path(key))
        return store

    def _read(self) -> dict[tuple[int, int, int], int]:
        assert self.path is not None
        try:
            raw = json.loads(self.path.read_text())
            return {tuple(int(p) for p in k.split(":")): int(v)  # type: ignore[misc]
                    for k, v in raw.get("streams", {}).items() if len(k.split(":")) == 3}
        except FileNotFoundError:
            return {}
        except (OSError, ValueError, TypeError, AttributeError) as exc:
            self.problem = f"{self.path}: cannot read the signing timestamps ({exc}); starting without them"
            return {}

    def accepted(self, stream: tuple[int, int, int], timestamp: int) -> None:
        self.streams[stream] = timestamp
        now = time.monotonic()
        if now >= self.next_save:
            self.next_save = now + SIGNING_SAVE_S
            self.save()

    def save(self) -> None:
        """Merge into the file under an exclusive lock: two processes of one key (the autopilot and its SITL)
        saving at once read the same file and the second write dropped the first one's streams (measured: 5
        of 5 trials of 300 saves each lost some), so a capture of the lost stretch armed a restarted vehicle."""
        if self.path is None:
            return
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            with self.path.with_name(f"{self.path.name}.lock").open("a") as lock:
                if fcntl is not None:
                    fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
                merged = self._read() if self.path.exists() else {}
                for k, v in self.streams.items():
                    merged[k] = max(v, merged.get(k, v))
                tmp = self.path.with_name(f"{self.path.name}.{os.getpid()}.tmp")
                tmp.write_text(json.dumps({"streams": {f"{a}:{b}:{c}": v
                                                       for (a, b, c), v in sorted(merged.items())}}, indent=1) + "\n")
                os.replace(tmp, self.path)
        except OSError as exc:
            self.problem = f"{self.path}: cannot keep the signing timestamps ({exc})"


def signing_key(passphrase: str | None = None, key_file: str | Path | None = None) -> bytes:
    """The 32-byte MAVLink 2 signing key: from a file (32 raw bytes, or 64 hex digits), or
    from a passphrase hashed with SHA-256, as MAVProxy's ``signing setup PASSPHRASE`` does."""
    if (passphrase is None) == (key_file is None):
        raise SigningError("give either a passphrase or a key file")
    if passphrase is not None:
        if not passphrase:
            raise SigningError("the passphrase is empty")
        return hashlib.sha256(passphrase.encode("utf-8")).digest()
    p = Path(key_file)  # type: ignore[arg-type]
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise SigningError(f"{p}: cannot read the key: {exc}") from None
    if len(raw) == 32:
        return raw
    text = raw.decode("ascii", errors="replace").strip()
    if len(text) == 64 and all(c in "0123456789abcdefABCDEF" for c in text):
        return bytes.fromhex(text)
    raise SigningError(f"{p}: a key file holds 32 raw bytes or 64 hex digits, got {len(raw)} bytes")


class DefendedMAVLink(mavlink2.MAVLink):
    """pymavlink's MAVLink 2, with the signature checked before any timestamp is taken, and the streams'
    timestamps kept per key for the whole process and across restarts (:class:`SigningStore`).

    pymavlink 2.4.50's check_signature stores a stream's timestamp *before* it
    checks the HMAC (docs/design.md §5), so one forged packet with a far-future
    timestamp makes every genuine packet after it look old: the real sender
    is locked out for good. Here the HMAC is verified first; only a genuine
    packet can move a stream's timestamp. The replay rules are the
    protocol's: a stream's timestamps must increase, and a new stream may
    start at most a minute behind our time.
    """

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        key = self.signing.secret_key
        if key is None:
            return False
        h = hashlib.new("sha256")
        h.update(key)
        h.update(msgbuf[:-6])
        if not hmac.compare_digest(h.digest()[:6], bytes(msgbuf[-6:])):
            return False  # forged or corrupted: it changes nothing
        tlow, thigh = self.mav_sign_unpacker.unpack(msgbuf[-12:-6])
        timestamp = tlow + (thigh << 32)
        stream_key = (msgbuf[-13], srcSystem, srcComponent)
        last = self.signing.stream_timestamps.get(stream_key)
        if last is not None and timestamp <= last:
            return False  # a replay
        if last is None and timestamp + NEW_STREAM_SLACK < self.signing.timestamp:
            return False  # a new stream from the past
        self.signing.stream_timestamps[stream_key] = timestamp
        self.signing.timestamp = max(self.signing.timestamp, timestamp)
        store = getattr(self, "signing_store", None)
        if store is not None:
            store.accepted(stream_key, timestamp)
        return True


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


def reset_parser(mav: mavlink2.MAVLink) -> None:
    """Drop whatever partial packet the parser holds: the next byte starts a packet."""
    mav.buf = bytearray()
    mav.buf_index = 0
    mav.expected_length = mavlink2.HEADER_LEN_V1 + 2


class Endpoint:
    """One MAVLink 2 connection with per-datagram parsing and optional tlog."""

    def __init__(self, url: str, sysid: int, compid: int, tlog: TlogWriter | None = None) -> None:
        if not url.startswith(URL_PREFIXES):
            raise LinkError(f"unsupported link URL {url!r} (expected e.g. udpin:127.0.0.1:14540)")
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
                and len(buf) >= 25 and self._is_peer(msg))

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
                    self.peer_signs = True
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


class TlogError(ValueError):
    """A .tlog that cannot be read (missing, or not a tlog)."""


def read_tlog(path: str) -> list[tuple[float, dict]]:
    """The packets of a .tlog as (wall time [s since the epoch], record), in file order.

    A record is the message's fields as a plain dict, plus ``type`` (the
    message name) and ``src`` ((system, component)), so readers need no
    pymavlink.

    Framing is done here (8-byte big-endian microseconds, then one MAVLink 1
    or 2 packet whose length its header gives), and each packet is decoded
    on its own with the MAVLink 2 ardupilotmega dialect: mavutil's tlog reader
    would switch protocol versions by writing os.environ. Undecodable
    packets are skipped; a file that is not a tlog at all is an error.
    """
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except OSError as exc:
        raise TlogError(f"{path}: cannot read: {exc}") from None
    mav = mavlink2.MAVLink(None)
    mav.robust_parsing = True
    out: list[tuple[float, dict]] = []
    i, n, bad = 0, len(data), 0
    while i + 8 + 8 <= n:
        stamp = int.from_bytes(data[i : i + 8], "big") * 1e-6
        j = i + 8
        magic = data[j]
        if magic == mavlink2.PROTOCOL_MARKER_V2:
            length = 10 + data[j + 1] + 2 + (13 if data[j + 2] & mavlink2.MAVLINK_IFLAG_SIGNED else 0)
        elif magic == mavlink2.PROTOCOL_MARKER_V1:
            length = 6 + data[j + 1] + 2
        else:
            bad += 1
            if bad > 100 and not out:
                raise TlogError(f"{path}: not a MAVLink telemetry log (no packet found)")
            i += 1  # resynchronise
            continue
        packet = data[j : j + length]
        i = j + length
        try:
            msgs = mav.parse_buffer(packet) or []
        except (mavlink2.MAVError, ValueError, TypeError, IndexError):
            msgs = []
        reset_parser(mav)
        for m in msgs:
            if m.get_type() != "BAD_DATA":
                rec = m.to_dict()
                rec["type"] = rec.pop("mavpackettype")
                rec["src"] = (m.get_srcSystem(), m.get_srcComponent())
                out.append((stamp, rec))
    if not out and n:
        raise TlogError(f"{path}: not a MAVLink telemetry log (no packet found)")
    return out


def read_dataflash(path: str, types: tuple[str, ...]) -> dict[str, list[dict]]:
    """The messages of these types in an ArduPilot DataFlash log (.bin), as plain dicts by type, in file order
    (pymavlink's DFReader; its field names: TimeUS, VN, C1, ...). TlogError for a file that is not one."""
    from pymavlink import DFReader

    try:
        with open(path, "rb") as fh:
            head = fh.read(3)
    except OSError as exc:
        raise TlogError(f"{path}: cannot read: {exc}") from None
    if head[:2] != bytes([0xA3, 0x95]):  # every DataFlash message starts with these two bytes
        raise TlogError(f"{path}: not an ArduPilot DataFlash log (it does not start with 0xA3 0x95)")
    try:
        log = DFReader.DFReader_binary(path, zero_time_base=True)
    except Exception as exc:  # DFReader raises what it meets: a clear message instead
        raise TlogError(f"{path}: not a readable DataFlash log: {exc}") from None
    out: dict[str, list[dict]] = {t: [] for t in types}
    try:
        while True:
            try:
                m = log.recv_match(type=list(types))
            except Exception:  # a log cut short (power lost mid-write): what was read so far
                break
            if m is None:
                break
            d = m.to_dict()
            d.pop("mavpackettype", None)
            out[m.get_type()].append(d)
    finally:
        log.close()
    return out
