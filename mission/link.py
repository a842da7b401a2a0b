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

    def send(self, msg: mavlink2.MAVLink_message) -> None:
        self.mav.send(msg)
        if self.tlog is not None:
            self.tlog.write(msg.get_msgbuf())
