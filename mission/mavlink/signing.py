"""MAVLink 2 message signing: the key, the newest accepted timestamps, and a parser that checks both.

A signed link (MAVLink 2's signing: a SHA-256 of the key, the packet and a 48-bit timestamp in 10 us units
since 2015-01-01) accepts a packet only when its signature is the key's and its timestamp is newer than the
last one accepted on that stream (link id, system, component). The timestamps are kept per key for the whole
process (one :class:`SigningStore`, so a packet accepted on one link is a replay on any other) and in a file
across restarts (docs/design.md §5).
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import time
from pathlib import Path
from typing import ClassVar

try:  # POSIX; elsewhere saves are not locked
    import fcntl
except ImportError:  # pragma: no cover
    fcntl = None  # type: ignore[assignment]

from pymavlink.dialects.v20 import ardupilotmega as mavlink2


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
