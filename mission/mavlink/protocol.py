"""The MAVLink mission protocol as plain state machines: what a vehicle stores, and how a client reads and writes it.

The protocol (MAVLink's mission microservice): a plan is a list of items, ``seq`` 0 .. count - 1, of one
mission type (MAV_MISSION_TYPE_MISSION, _FENCE, _RALLY).

- Upload: the client sends MISSION_COUNT; the vehicle asks for each item in turn with MISSION_REQUEST_INT
  and the client answers with MISSION_ITEM_INT; after the last one the vehicle sends MISSION_ACK with the
  result (MAV_MISSION_ACCEPTED, or why not).
- Download: the client sends MISSION_REQUEST_LIST; the vehicle answers MISSION_COUNT; the client asks for
  each item with MISSION_REQUEST_INT and ends with MISSION_ACK.
- Timeouts and retries, the protocol's defaults: a side that waits for the answer to MISSION_COUNT,
  MISSION_REQUEST_LIST or the last item gives it TIMEOUT_S (1.5 s), and ITEM_TIMEOUT_S (0.25 s) for an
  item; it asks again up to MAX_RETRIES (5) times, and then gives up.

:class:`MissionStore` is a vehicle's side. Unlike ArduPilot's, its uploads are atomic: a new plan replaces
the stored one only when every item has arrived and the plan is accepted; an upload cut off, cancelled or
refused leaves the old plan as it was (measured with ArduRover 4.6.2: an upload cut off after MISSION_COUNT
4 left a 6-item mission cut down to 4 items). Like ArduPilot's, item 0 of a mission is the vehicle's home: a
download gives the home there, whatever was uploaded at seq 0. :class:`Download` and :class:`Upload` are a
client's side (the autopilot reading the vehicle's plan when a run starts; writing its own path to an
empty vehicle).

Pure: the caller passes the time in and gives an :class:`Outbox` that puts the messages on the wire (the
sides' link modules). Times in s.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple, Protocol

MISSION, FENCE, RALLY = 0, 1, 2  # MAV_MISSION_TYPE
TYPE_NAMES = {MISSION: "mission", FENCE: "fence", RALLY: "rally"}
# MAV_MISSION_RESULT
ACCEPTED, ERROR, UNSUPPORTED_FRAME, UNSUPPORTED, NO_SPACE, INVALID = 0, 1, 2, 3, 4, 5
INVALID_PARAM1, INVALID_PARAM2, INVALID_PARAM3, INVALID_PARAM4 = 6, 7, 8, 9
INVALID_PARAM5_X, INVALID_PARAM6_Y, INVALID_PARAM7 = 10, 11, 12
INVALID_SEQUENCE, DENIED, OPERATION_CANCELLED = 13, 14, 15
RESULT_NAMES = {
    ACCEPTED: "ACCEPTED", ERROR: "ERROR", UNSUPPORTED_FRAME: "UNSUPPORTED_FRAME", UNSUPPORTED: "UNSUPPORTED",
    NO_SPACE: "NO_SPACE", INVALID: "INVALID", INVALID_PARAM1: "INVALID_PARAM1", INVALID_PARAM2: "INVALID_PARAM2",
    INVALID_PARAM3: "INVALID_PARAM3", INVALID_PARAM4: "INVALID_PARAM4", INVALID_PARAM5_X: "INVALID_PARAM5_X",
    INVALID_PARAM6_Y: "INVALID_PARAM6_Y", INVALID_PARAM7: "INVALID_PARAM7", INVALID_SEQUENCE: "INVALID_SEQUENCE",
    DENIED: "DENIED", OPERATION_CANCELLED: "OPERATION_CANCELLED",
}
TIMEOUT_S = 1.5  # [s] for the answer to MISSION_COUNT / MISSION_REQUEST_LIST, and for the final MISSION_ACK
ITEM_TIMEOUT_S = 0.25  # [s] for one item
MAX_RETRIES = 5
CAPACITY = 1000  # items of one type a store keeps (ArduRover 4.6.2 SITL took 600 and refused 700, measured)

Peer = tuple[int, int]  # (system id, component id) of the other end


class Item(NamedTuple):
    """MISSION_ITEM_INT's fields: x, y latitude and longitude [1e-7 deg] in a global frame (or local x, y
    [1e-4 m]), z [m]; params as the command defines them."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int = MISSION

    def same(self, other: Item) -> bool:
        """Equal but for ``current`` (which a vehicle sets as it goes) and NaNs (equal to NaNs)."""
        a, b = self._replace(current=0), other._replace(current=0)
        return all(p == q or (p != p and q != q) for p, q in zip(a, b, strict=True))


class Outbox(Protocol):
    """Puts the protocol's messages on the wire, to ``peer``."""

    def mission_count(self, peer: Peer, count: int, mission_type: int) -> None: ...
    def mission_request(self, peer: Peer, seq: int, mission_type: int) -> None: ...
    def mission_item(self, peer: Peer, item: Item) -> None: ...
    def mission_ack(self, peer: Peer, result: int, mission_type: int) -> None: ...
    def mission_request_list(self, peer: Peer, mission_type: int) -> None: ...


class Refusal(NamedTuple):
    """Why a plan is not taken: the MAV_MISSION_RESULT and the reason in words."""

    result: int
    why: str


def result_name(result: int) -> str:
    return f"MAV_MISSION_{RESULT_NAMES.get(result, str(result))}"


# --------------------------------------------------------------------- vehicle side


@dataclass
class _Receiving:
    """An upload in progress: from whom, how many, what has arrived, the request outstanding."""

    peer: Peer
    mission_type: int
    count: int
    items: list[Item]
    asked_at: float
    tries: int = 1


class MissionStore:
    """A vehicle's plans, one per mission type, with the vehicle's side of the protocol.

    ``home()`` gives item 0 of a mission on download (ArduPilot's convention). ``check(items)`` may refuse a
    fully received plan (a :class:`Refusal`): it is not stored, the client gets the refusal's result, and
    ``say`` the reason. ``say(text, level)`` reports events (the vehicle's STATUSTEXT). One upload at a time;
    one from another peer meanwhile is refused (MAV_MISSION_DENIED). ``changed`` counts accepted changes.
    """

    def __init__(self, out: Outbox, home: Callable[[], Item], say: Callable[[str, str], None],
                 check: Callable[[tuple[Item, ...]], Refusal | None] | None = None,
                 types: tuple[int, ...] = (MISSION, FENCE), capacity: int = CAPACITY) -> None:
        self.out = out
        self.home = home
        self.say = say
        self.check = check
        self.types = types
        self.capacity = capacity
        self.plans: dict[int, tuple[Item, ...]] = {t: () for t in types}
        self.receiving: _Receiving | None = None
        self.last_done: tuple[Peer, int, int, int] | None = None  # (peer, type, count, result) of the last upload
        self.changed = 0
        self.current = 0  # the mission's current item (MISSION_CURRENT); 0 before any

    def items(self, mission_type: int = MISSION) -> tuple[Item, ...]:
        """The stored plan as a download gives it (a mission's item 0 is home)."""
        plan = self.plans.get(mission_type, ())
        if mission_type == MISSION and plan:
            return (self.home()._replace(seq=0, current=int(self.current == 0)), *plan[1:])
        return plan

    def _supported(self, peer: Peer, mission_type: int) -> bool:
        if mission_type in self.types:
            return True
        self.out.mission_ack(peer, UNSUPPORTED, mission_type)
        return False

    # upload
    def count(self, peer: Peer, count: int, mission_type: int, now: float) -> None:
        """MISSION_COUNT: an upload starts (or restarts, from the same peer)."""
        if not self._supported(peer, mission_type):
            return
        r = self.receiving
        if r is not None and r.peer != peer:
            self.out.mission_ack(peer, DENIED, mission_type)
            self.say(f"upload from {peer[0]}:{peer[1]} refused: an upload from {r.peer[0]}:{r.peer[1]} is in "
                     "progress", "WARNING")
            return
        what = TYPE_NAMES.get(mission_type, str(mission_type))
        if count == 0:
            self.receiving = None
            self.out.mission_ack(peer, INVALID, mission_type)
            self.say(f"{what} upload of 0 items refused (MISSION_CLEAR_ALL clears); the {what} is kept", "WARNING")
            return
        if count > self.capacity:
            self.receiving = None
            self.out.mission_ack(peer, NO_SPACE, mission_type)
            self.say(f"{what} upload of {count} items refused: at most {self.capacity}; the {what} is kept",
                     "WARNING")
            return
        self.receiving = _Receiving(peer, mission_type, count, [], now)
        self.out.mission_request(peer, 0, mission_type)

    def item(self, peer: Peer, item: Item, now: float) -> None:
        """MISSION_ITEM_INT (or MISSION_ITEM, converted by the link) of the upload in progress."""
        r = self.receiving
        if r is None or r.peer != peer or item.mission_type != r.mission_type:
            done = self.last_done
            if r is None and done is not None and done[:2] == (peer, item.mission_type) and item.seq == done[2] - 1:
                self.out.mission_ack(peer, done[3], item.mission_type)  # our ACK was lost: the client resent
            return  # otherwise not asked for: a stray
        expected = len(r.items)
        if item.seq != expected:  # a resend of one we have, or one ahead: ask for the one we need again
            self.out.mission_request(peer, expected, r.mission_type)
            r.asked_at = now
            return
        r.items.append(item)
        r.tries = 1
        r.asked_at = now
        if len(r.items) < r.count:
            self.out.mission_request(peer, len(r.items), r.mission_type)
            return
        self.receiving = None
        plan = tuple(r.items)
        what = TYPE_NAMES.get(r.mission_type, str(r.mission_type))
        refusal = self.check(plan) if self.check is not None and r.mission_type == MISSION else None
        self.last_done = (peer, r.mission_type, r.count, ACCEPTED if refusal is None else refusal.result)
        if refusal is not None:
            self.out.mission_ack(peer, refusal.result, r.mission_type)
            self.say(f"{what} refused ({result_name(refusal.result)}): {refusal.why}; the old {what} is kept",
                     "WARNING")
            return
        self.plans[r.mission_type] = plan
        self.changed += 1
        if r.mission_type == MISSION:
            self.current = 1 if len(plan) > 1 else 0
        self.out.mission_ack(peer, ACCEPTED, r.mission_type)
        self.say(f"{what} of {len(plan)} items received", "INFO")

    def cancel(self, peer: Peer, mission_type: int) -> None:
        """A MISSION_ACK from the uploading peer before the end: it gave up (OPERATION_CANCELLED or an error)."""
        r = self.receiving
        if r is not None and r.peer == peer and r.mission_type == mission_type:
            self.receiving = None
            what = TYPE_NAMES.get(mission_type, str(mission_type))
            self.say(f"{what} upload cancelled by {peer[0]}:{peer[1]} after {len(r.items)} of {r.count} items; the "
                     f"old {what} is kept", "WARNING")

    def tick(self, now: float) -> None:
        """Ask again for an item that did not come; give the upload up after MAX_RETRIES."""
        r = self.receiving
        if r is None or now - r.asked_at < ITEM_TIMEOUT_S:
            return
        if r.tries >= MAX_RETRIES:
            self.receiving = None
            self.out.mission_ack(r.peer, OPERATION_CANCELLED, r.mission_type)
            what = TYPE_NAMES.get(r.mission_type, str(r.mission_type))
            self.say(f"{what} upload from {r.peer[0]}:{r.peer[1]} cut off after {len(r.items)} of {r.count} items; "
                     f"the old {what} is kept", "WARNING")
            return
        r.tries += 1
        r.asked_at = now
        self.out.mission_request(r.peer, len(r.items), r.mission_type)

    # download, clear
    def request_list(self, peer: Peer, mission_type: int) -> None:
        if self._supported(peer, mission_type):
            self.out.mission_count(peer, len(self.items(mission_type)), mission_type)

    def request(self, peer: Peer, seq: int, mission_type: int) -> None:
        """MISSION_REQUEST_INT (or MISSION_REQUEST) of a download: the item, or INVALID_SEQUENCE."""
        if not self._supported(peer, mission_type):
            return
        items = self.items(mission_type)
        if not 0 <= seq < len(items):
            self.out.mission_ack(peer, INVALID_SEQUENCE, mission_type)
            return
        self.out.mission_item(peer, items[seq])

    def clear_all(self, peer: Peer, mission_type: int) -> None:
        """MISSION_CLEAR_ALL (MAV_MISSION_TYPE_ALL: every type)."""
        types = self.types if mission_type == 255 else (mission_type,)
        if mission_type != 255 and not self._supported(peer, mission_type):
            return
        for t in types:
            self.plans[t] = ()
        self.current = 0
        self.changed += 1
        self.out.mission_ack(peer, ACCEPTED, mission_type)
        self.say(f"{'every plan' if mission_type == 255 else TYPE_NAMES.get(mission_type)} cleared by "
                 f"{peer[0]}:{peer[1]}", "INFO")

    def set_current(self, seq: int) -> bool:
        """MISSION_SET_CURRENT / MAV_CMD_DO_SET_MISSION_CURRENT: False for an item the mission does not have."""
        if not 0 <= seq < len(self.items(MISSION)):
            return False
        self.current = seq
        return True


# --------------------------------------------------------------------- client side


class _Transfer:
    """What the two client transfers share: the peer, the retries, the outcome."""

    def __init__(self, out: Outbox, peer: Peer, mission_type: int, now: float) -> None:
        self.out = out
        self.peer = peer
        self.mission_type = mission_type
        self.sent_at = now
        self.timeout = TIMEOUT_S
        self.tries = 1
        self.done = False
        self.error: str | None = None  # why it failed, when done without success

    def _fail(self, why: str) -> None:
        self.done, self.error = True, why

    def _resend(self) -> None:
        raise NotImplementedError

    def tick(self, now: float) -> None:
        if self.done or now - self.sent_at < self.timeout:
            return
        if self.tries >= MAX_RETRIES:
            self._fail(f"no answer from {self.peer[0]}:{self.peer[1]} after {self.tries} tries")
            return
        self.tries += 1
        self.sent_at = now
        self._resend()


class Download(_Transfer):
    """Reads a vehicle's plan of one type. ``items`` once ``done`` without ``error``."""

    def __init__(self, out: Outbox, peer: Peer, mission_type: int, now: float) -> None:
        super().__init__(out, peer, mission_type, now)
        self.count: int | None = None
        self.items: list[Item] = []
        out.mission_request_list(peer, mission_type)

    def _resend(self) -> None:
        if self.count is None:
            self.out.mission_request_list(self.peer, self.mission_type)
        else:
            self.out.mission_request(self.peer, len(self.items), self.mission_type)

    def on_count(self, peer: Peer, count: int, mission_type: int, now: float) -> None:
        if self.done or peer != self.peer or mission_type != self.mission_type or self.count is not None:
            return
        self.count = count
        self.tries, self.sent_at, self.timeout = 1, now, ITEM_TIMEOUT_S
        if count == 0:
            self.done = True
            return
        self.out.mission_request(self.peer, 0, self.mission_type)

    def on_item(self, peer: Peer, item: Item, now: float) -> None:
        if self.done or peer != self.peer or item.mission_type != self.mission_type or self.count is None:
            return
        if item.seq != len(self.items):
            return  # a late answer to an earlier request: the retry asks for the one we need
        self.items.append(item)
        self.tries, self.sent_at = 1, now
        if len(self.items) < self.count:
            self.out.mission_request(self.peer, len(self.items), self.mission_type)
            return
        self.out.mission_ack(self.peer, ACCEPTED, self.mission_type)
        self.done = True

    def on_ack(self, peer: Peer, result: int, mission_type: int, now: float) -> None:
        """A MISSION_ACK during a download is the vehicle's refusal (no such type, a bad sequence)."""
        if not self.done and peer == self.peer and mission_type == self.mission_type and result != ACCEPTED:
            self._fail(f"the vehicle answered {result_name(result)}")


class Upload(_Transfer):
    """Writes a plan of one type to a vehicle. ``done`` with ``error`` None once the vehicle accepted it."""

    def __init__(self, out: Outbox, peer: Peer, items: list[Item] | tuple[Item, ...], now: float) -> None:
        mission_type = items[0].mission_type if items else MISSION
        super().__init__(out, peer, mission_type, now)
        self.plan = tuple(items)
        self.result: int | None = None
        self.last_sent: int | None = None  # the seq of the last item sent
        out.mission_count(peer, len(self.plan), mission_type)

    def _resend(self) -> None:
        """Nothing asked for since: the count again, or the last item again (its request or our item was lost)."""
        if self.last_sent is None:
            self.out.mission_count(self.peer, len(self.plan), self.mission_type)
        else:
            self.out.mission_item(self.peer, self.plan[self.last_sent])

    def on_request(self, peer: Peer, seq: int, mission_type: int, now: float) -> None:
        if self.done or peer != self.peer or mission_type != self.mission_type:
            return
        if not 0 <= seq < len(self.plan):
            self.out.mission_ack(self.peer, INVALID_SEQUENCE, self.mission_type)
            self._fail(f"the vehicle asked for item {seq} of {len(self.plan)}")
            return
        self.tries, self.sent_at = 1, now
        self.last_sent = seq
        self.out.mission_item(self.peer, self.plan[seq])

    def on_ack(self, peer: Peer, result: int, mission_type: int, now: float) -> None:
        if self.done or peer != self.peer or mission_type != self.mission_type:
            return
        self.result = result
        self.done = True
        if result != ACCEPTED:
            self.error = f"the vehicle refused it: {result_name(result)}"
