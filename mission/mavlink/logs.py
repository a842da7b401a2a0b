"""Reading what a run's links recorded: .tlog files (this project's and ground stations') and ArduPilot's
DataFlash logs (.bin), as plain records, so their readers need no pymavlink; and the .tlog writer.

The .tlog format (what pymavlink's mavlogdump reads): for each packet an 8-byte big-endian timestamp in
microseconds since the epoch, then the raw packet. The writer is this project's own, because mavutil's
logfile misses UDP reception (docs/design.md §5).
"""

from __future__ import annotations

import struct
import time
from pathlib import Path
from types import TracebackType
from typing import BinaryIO

from pymavlink.dialects.v20 import ardupilotmega as mavlink2


def reset_parser(mav: mavlink2.MAVLink) -> None:
    """Drop whatever partial packet the parser holds: the next byte starts a packet."""
    mav.buf = bytearray()
    mav.buf_index = 0
    mav.expected_length = mavlink2.HEADER_LEN_V1 + 2


class TlogWriter:
    """Writes a .tlog: per packet, 8 bytes big-endian microseconds since the epoch, then the packet.

    ``clock`` gives seconds since the epoch (time.time by default; a test may
    pass its own). Both directions go to the same file in the order seen.
    """

    def __init__(self, path: str | Path, clock: object = time.time) -> None:
        self.path = Path(path)
        self._fh: BinaryIO = self.path.open("wb")
        self._clock = clock
        self.packets = 0

    def write(self, packet: bytes | bytearray) -> None:
        stamp = int(self._clock() * 1e6)  # type: ignore[operator]
        self._fh.write(struct.pack(">Q", stamp))
        self._fh.write(packet)
        self.packets += 1

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.close()

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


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
