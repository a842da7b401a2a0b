"""MAVLink plumbing both processes share: the one place that opens pymavlink connections.

:class:`Endpoint` wraps a mavutil connection so that:

- it speaks MAVLink 2 (common dialect) without touching the environment:
  the connection's parser and packer are replaced by a
  ``pymavlink.dialects.v20.common.MAVLink`` object, and mavutil's receive
  path (which switches protocol versions by writing os.environ,
  DESIGN.md §5) is never used;
- each UDP datagram is parsed on its own: a truncated packet is dropped and
  cannot corrupt the next datagram;
- malformed input is counted (``rejected``), never raised;
- every packet both ways goes to a .tlog when one is given (mavutil's own
  logfile misses UDP reception).

The sides' own ``link.py`` modules translate messages to and from plain
records; nothing else imports pymavlink.
"""

from __future__ import annotations

import select

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from mission.wire import TlogWriter

URL_PREFIXES = ("udpin:", "udpout:", "udp:", "tcp:", "tcpin:", "/dev/")


class LinkError(OSError):
    """A link that cannot be opened (bad URL, port in use, no such device)."""


class Endpoint:
    """One MAVLink 2 connection with per-datagram parsing and optional tlog."""

    def __init__(self, url: str, sysid: int, compid: int, tlog: TlogWriter | None = None) -> None:
        if not url.startswith(URL_PREFIXES):
            raise LinkError(f"unsupported link URL {url!r} (expected e.g. udpin:127.0.0.1:14540)")
        try:
            conn = mavutil.mavlink_connection(url, source_system=sysid, source_component=compid)
        except (OSError, ValueError, IndexError) as exc:
            raise LinkError(f"cannot open link {url!r}: {exc}") from None
        conn.mav = mavlink2.MAVLink(conn, srcSystem=sysid, srcComponent=compid)
        conn.mav.robust_parsing = True
        conn.first_byte = False
        self.url = url
        self.conn = conn
        self.mav = conn.mav
        self.tlog = tlog
        self.rejected = 0

    def fileno(self) -> int:
        return self.conn.port.fileno()

    def close(self) -> None:
        self.conn.close()

    def wait(self, timeout: float) -> bool:
        """Block up to timeout [s] for input; True if something arrived."""
        r, _, _ = select.select([self.conn.port], [], [], max(0.0, timeout))
        return bool(r)

    def receive(self) -> list[mavlink2.MAVLink_message]:
        """Drain the socket: the valid messages, in order (bad data counted and dropped)."""
        out: list[mavlink2.MAVLink_message] = []
        conn, mav = self.conn, self.mav
        while True:
            try:
                data = conn.recv()
            except OSError:
                break
            if not data:
                break
            try:
                msgs = mav.parse_buffer(data) or []
            except (mavlink2.MAVError, ValueError, TypeError, IndexError):
                msgs = []
                self.rejected += 1
            # UDP carries whole packets: a truncated tail must not join the next datagram
            mav.buf = bytearray()
            mav.buf_index = 0
            mav.expected_length = mavlink2.HEADER_LEN_V1 + 2
            for msg in msgs:
                if msg.get_type() == "BAD_DATA":
                    self.rejected += 1
                    continue
                if self.tlog is not None:
                    self.tlog.write(msg.get_msgbuf())
                out.append(msg)
        return out

    def poll(self) -> list:
        """Drain the socket and translate: the side's records, in order (see ``_translate``)."""
        out = []
        for msg in self.receive():
            rec = self._translate(msg)
            if rec is not None:
                out.append(rec)
        return out

    def _translate(self, msg: mavlink2.MAVLink_message) -> object | None:
        """A side's record for msg, or None to ignore it; the sides' links override this."""
        return msg

    def send(self, msg: mavlink2.MAVLink_message) -> None:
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
    on its own with the MAVLink 2 common dialect: mavutil's tlog reader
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
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = mavlink2.HEADER_LEN_V1 + 2
        for m in msgs:
            if m.get_type() != "BAD_DATA":
                rec = m.to_dict()
                rec["type"] = rec.pop("mavpackettype")
                rec["src"] = (m.get_srcSystem(), m.get_srcComponent())
                out.append((stamp, rec))
    if not out and n:
        raise TlogError(f"{path}: not a MAVLink telemetry log (no packet found)")
    return out
