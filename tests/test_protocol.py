"""The mission protocol's state machines (mission/mavlink/protocol.py) in memory: a store and its clients over a wire that a
test can cut, delay and corrupt, with the protocol's timeouts and retries on a clock the test turns."""

from __future__ import annotations

import itertools
import math
import random

import pytest
from hypothesis import given
from hypothesis import strategies as st

from mission.load import load
from mission.mavlink.protocol import (
    ACCEPTED,
    DENIED,
    FENCE,
    INVALID,
    INVALID_PARAM2,
    INVALID_PARAM5_X,
    INVALID_SEQUENCE,
    ITEM_TIMEOUT_S,
    MAX_RETRIES,
    MISSION,
    NO_SPACE,
    RALLY,
    TIMEOUT_S,
    UNSUPPORTED,
    UNSUPPORTED_FRAME,
    Download,
    Item,
    MissionStore,
    Refusal,
    Upload,
)
from mission.plan import ItemError, items_from_path, plan_from_items, sample_path

VEHICLE, GCS, OTHER = (1, 1), (255, 190), (250, 190)
HOME = Item(0, 0, 16, 0, 1, 0.0, 0.0, 0.0, 0.0, 464500000, 65500000, 372.0)


def waypoint(seq: int, lat: float, lon: float, command: int = 16, frame: int = 3, **kw: float) -> Item:
    return Item(seq, frame, command, 0, 1, kw.get("p1", 0.0), kw.get("p2", 0.0), 0.0, kw.get("p4", math.nan),
                round(lat * 1e7), round(lon * 1e7), 0.0)


def plan(n: int = 6) -> list[Item]:
    """Item 0 (home) and n waypoints 30 m apart going north-east."""
    return [HOME] + [waypoint(i, 46.45 + 2.7e-4 * i, 6.55 + 3.9e-4 * i) for i in range(1, n + 1)]


class Wire:
    """Messages between the store and the clients, delivered when the test says; drop() loses the next ones."""

    def __init__(self) -> None:
        self.queue: list[tuple[str, tuple[int, int], tuple[int, int], tuple]] = []  # (kind, src, dst, args)
        self.drop_next = 0
        self.sent: list[tuple[str, tuple]] = []

    def box(self, src: tuple[int, int]) -> Box:
        return Box(self, src)

    def put(self, kind: str, src: tuple[int, int], dst: tuple[int, int], args: tuple) -> None:
        self.sent.append((kind, args))
        if self.drop_next:
            self.drop_next -= 1
            return
        self.queue.append((kind, src, dst, args))


class Box:
    def __init__(self, wire: Wire, src: tuple[int, int]) -> None:
        self.wire, self.src = wire, src

    def mission_count(self, peer, count, mission_type):
        self.wire.put("count", self.src, peer, (count, mission_type))

    def mission_request(self, peer, seq, mission_type):
        self.wire.put("request", self.src, peer, (seq, mission_type))

    def mission_item(self, peer, item):
        self.wire.put("item", self.src, peer, (item,))

    def mission_ack(self, peer, result, mission_type):
        self.wire.put("ack", self.src, peer, (result, mission_type))

    def mission_request_list(self, peer, mission_type):
        self.wire.put("request_list", self.src, peer, (mission_type,))


class World:
    """One store (the vehicle) and the clients of the peers; run() delivers and ticks until quiet."""

    def __init__(self, check=None, capacity: int = 1000) -> None:
        self.wire = Wire()
        self.said: list[tuple[str, str]] = []
        self.store = MissionStore(self.wire.box(VEHICLE), lambda: HOME, lambda t, lvl: self.said.append((t, lvl)),
                                  check, capacity=capacity)
        self.clients: dict[tuple[int, int], Upload | Download] = {}
        self.now = 0.0
        self.acks: dict[tuple[int, int], list[int]] = {}

    def deliver(self, kind: str, src, dst, args) -> None:
        now, st_ = self.now, self.store
        if dst == VEHICLE:
            if kind == "count":
                st_.count(src, *args, now)
            elif kind == "item":
                st_.item(src, args[0], now)
            elif kind == "request_list":
                st_.request_list(src, args[0])
            elif kind == "request":
                st_.request(src, args[0], args[1])
            elif kind == "ack":
                st_.cancel(src, args[1])
            return
        if kind == "ack":
            self.acks.setdefault(dst, []).append(args[0])
        c = self.clients.get(dst)
        if c is None:
            return
        if kind == "request" and isinstance(c, Upload):
            c.on_request(src, args[0], args[1], now)
        elif kind == "ack":
            c.on_ack(src, args[0], args[1], now)
        elif kind == "count" and isinstance(c, Download):
            c.on_count(src, args[0], args[1], now)
        elif kind == "item" and isinstance(c, Download):
            c.on_item(src, args[0], now)

    def run(self, seconds: float = 20.0, dt: float = 0.01, until=None) -> None:
        end = self.now + seconds
        while self.now < end:
            while self.wire.queue:
                self.deliver(*self.wire.queue.pop(0))
                if until is not None and until():
                    return
            if until is not None and until():
                return
            self.now += dt
            self.store.tick(self.now)
            for c in self.clients.values():
                c.tick(self.now)

    def upload(self, items, peer=GCS) -> Upload:
        up = Upload(self.wire.box(peer), VEHICLE, items, self.now)
        self.clients[peer] = up
        self.run(until=lambda: up.done and not self.wire.queue)
        return up

    def download(self, mission_type: int = MISSION, peer=GCS) -> Download:
        dl = Download(self.wire.box(peer), VEHICLE, mission_type, self.now)
        self.clients[peer] = dl
        self.run(until=lambda: dl.done and not self.wire.queue)
        return dl


def test_an_upload_comes_back_item_for_item_with_home_at_item_0() -> None:
    w = World()
    items = plan()
    up = w.upload(items)
    assert up.done and up.error is None and up.result == ACCEPTED
    dl = w.download()
    assert dl.done and dl.error is None
    assert dl.items[0].x == HOME.x and dl.items[0].y == HOME.y  # ArduPilot's convention: item 0 is home
    assert all(a.same(b) for a, b in zip(dl.items[1:], items[1:], strict=True)) and len(dl.items) == len(items)
    assert ("mission of 7 items received", "INFO") in w.said


def test_lost_requests_and_items_are_asked_for_again_within_the_retries() -> None:
    w = World()
    lost = {"n": 0}
    put = w.wire.put

    def lossy(kind, src, dst, args):  # every third message lost, the ACK included
        lost["n"] += 1
        if lost["n"] % 3 == 0:
            w.wire.sent.append((kind, args))
            return
        put(kind, src, dst, args)

    w.wire.put = lossy  # type: ignore[method-assign]
    up = w.upload(plan(20))
    assert up.done and up.error is None, up.error
    w.wire.put = put  # type: ignore[method-assign]
    assert len(w.store.items()) == 21
    requests = [a for k, a in w.wire.sent if k == "request"]
    assert len(requests) > 21  # some were asked again


def test_an_upload_cut_off_halfway_leaves_the_old_mission() -> None:
    w = World()
    assert w.upload(plan(4)).result == ACCEPTED
    old = w.store.items()
    up = Upload(w.wire.box(GCS), VEHICLE, plan(10), w.now)
    w.clients[GCS] = up
    w.run(until=lambda: len([k for k, _ in w.wire.sent if k == "item"]) >= 4 + 5 + 5)  # halfway through
    w.wire.put = lambda *a: None  # type: ignore[method-assign]  # the link is cut
    w.run(MAX_RETRIES * TIMEOUT_S + 1.0)
    assert w.store.items() == old
    assert w.store.receiving is None
    assert any("cut off after" in t and "the old mission is kept" in t for t, _ in w.said), w.said
    # the vehicle gave up after the protocol's retries: 1 + MAX_RETRIES - 1 requests for the missing item
    assert up.done and up.error is not None


def test_a_full_store_a_count_of_0_a_stranger_during_an_upload_and_an_unsupported_type_are_refused() -> None:
    w = World(capacity=50)
    assert w.upload(plan(3)).result == ACCEPTED
    old = w.store.items()
    w.wire.queue.append(("count", GCS, VEHICLE, (65535, MISSION)))  # a count no plan of this size has
    w.run(1.0)
    assert w.acks[GCS][-1] == NO_SPACE and w.store.items() == old
    for count, result in ((51, NO_SPACE), (0, INVALID)):
        assert w.upload([HOME] * count).result == result, count
        assert w.store.items() == old
    assert any("0 items refused" in t for t, _ in w.said) and any("at most 50" in t for t, _ in w.said)
    # one upload at a time: another peer meanwhile is denied and the first goes on
    up = Upload(w.wire.box(GCS), VEHICLE, plan(5), w.now)
    w.clients[GCS] = up
    w.run(until=lambda: w.store.receiving is not None)
    other = Upload(w.wire.box(OTHER), VEHICLE, plan(2), w.now)
    w.clients[OTHER] = other
    w.run(until=lambda: up.done and other.done and not w.wire.queue)
    assert other.result == DENIED and up.result == ACCEPTED and len(w.store.items()) == 6
    rally = Download(w.wire.box(GCS), VEHICLE, RALLY, w.now)
    w.clients[GCS] = rally
    w.run(until=lambda: rally.done)
    assert rally.error is not None and "UNSUPPORTED" in rally.error
    assert UNSUPPORTED == 3


def test_a_refused_plan_is_acked_with_the_checks_result_and_the_old_one_kept() -> None:
    def check(items):
        try:
            plan_from_items(items)
        except ItemError as exc:
            return Refusal(exc.result, str(exc))
        return None

    w = World(check)
    assert w.upload(plan()).result == ACCEPTED
    old = w.store.items()
    speed_nan = plan()
    speed_nan.insert(2, Item(2, 2, 178, 0, 1, 1.0, math.nan, -1.0, 0.0, 0, 0, 0.0))
    speed_nan = [it._replace(seq=i) for i, it in enumerate(speed_nan)]
    local = plan()
    local[3] = local[3]._replace(frame=1)  # MAV_FRAME_LOCAL_NED
    unset = plan()
    unset[2] = unset[2]._replace(x=0, y=0)
    for items, result in ((speed_nan, INVALID_PARAM2), (local, UNSUPPORTED_FRAME), (unset, INVALID_PARAM5_X),
                          (plan(1), INVALID)):
        assert w.upload(items).result == result
        assert w.store.items() == old
    assert sum("the old mission is kept" in t for t, _ in w.said) == 4


def test_a_download_survives_loss_and_gives_up_on_a_silent_vehicle() -> None:
    w = World()
    w.upload(plan(8))
    w.wire.drop_next = 3  # the request list, and the first answers
    dl = w.download()
    assert dl.done and dl.error is None and len(dl.items) == 9
    w.wire.put = lambda *a: None  # type: ignore[method-assign]
    t0 = w.now
    dl = w.download()
    assert dl.done and dl.error is not None and "after 5 tries" in dl.error
    assert w.now - t0 == pytest.approx(MAX_RETRIES * TIMEOUT_S, abs=0.05)
    assert ITEM_TIMEOUT_S < TIMEOUT_S


def test_a_bad_sequence_in_a_download_is_refused() -> None:
    w = World()
    w.upload(plan(2))
    w.store.request(GCS, 7, MISSION)
    assert w.wire.sent[-1] == ("ack", (INVALID_SEQUENCE, MISSION))


def test_a_fence_is_kept_beside_the_mission() -> None:
    w = World()
    fence = [Item(i, 5, 5001, 0, 1, 4.0, 0.0, 0.0, 0.0, round(lat * 1e7), round(lon * 1e7), 0.0, FENCE)
             for i, (lat, lon) in enumerate([(46.449, 6.549), (46.449, 6.556), (46.453, 6.556), (46.453, 6.549)])]
    assert w.upload(fence).result == ACCEPTED
    assert w.upload(plan()).result == ACCEPTED
    dl = w.download(FENCE)
    assert [it.x for it in dl.items] == [it.x for it in fence]
    p = plan_from_items(w.download().items, fence=dl.items)
    assert len(p.fence.polygons) == 1 and p.fence.polygons[0][1] is True
    w.store.clear_all(GCS, 255)
    assert w.store.items() == () and w.store.items(FENCE) == ()


@given(st.lists(st.tuples(st.sampled_from(["count", "item", "request_list", "request", "ack"]),
                          st.integers(-5, 70000), st.sampled_from([MISSION, FENCE, RALLY, 7])), max_size=200),
       st.randoms())
def test_random_protocol_messages_never_raise_and_never_half_replace_a_plan(msgs, rnd: random.Random) -> None:
    w = World()
    w.upload(plan(3))
    before = w.store.items()
    for kind, n, mtype in msgs:
        peer = rnd.choice([GCS, OTHER])
        if kind == "count":
            w.store.count(peer, max(0, min(65535, n)), mtype, w.now)
        elif kind == "item":
            w.store.item(peer, waypoint(max(0, min(65535, n)), 46.45, 6.55)._replace(mission_type=mtype), w.now)
        elif kind == "request_list":
            w.store.request_list(peer, mtype)
        elif kind == "request":
            w.store.request(peer, n, mtype)
        else:
            w.store.cancel(peer, mtype)
        w.now += 0.1
        w.store.tick(w.now)
    items = w.store.items()
    # the mission is the old one, or one accepted whole (every item in sequence)
    assert items == before or [it.seq for it in items] == list(range(len(items)))


# --------------------------------------------------------------------- paths as items


@pytest.mark.parametrize("name", ["paper", "lemniscate", "circle", "harbour"])
def test_a_path_sent_as_waypoints_stays_within_a_tenth_of_a_metre_of_it(name: str) -> None:
    from mission.geodesy import geodetic_to_ned

    m = load(name)
    lo, hi = m.theta_start(), m.theta_end()
    items = items_from_path(m.path.path, lo, hi, (m.origin.lat, m.origin.lon, m.origin.alt), m.u_d)
    p = plan_from_items(items)
    assert p.speed == pytest.approx(m.u_d) and p.notes == ()
    pts = [geodetic_to_ned(la, lo_, m.origin.lat, m.origin.lon) for la, lo_, _ in p.waypoints]
    # every point of the path lies within 0.1 m of the polyline drawn through the waypoints
    worst = 0.0
    for k in range(4001):
        x, y = m.path.path.point(lo + (hi - lo) * k / 4000)
        best = math.inf
        for (ax, ay), (bx, by) in itertools.pairwise(pts):
            dx, dy = bx - ax, by - ay
            t = max(0.0, min(1.0, ((x - ax) * dx + (y - ay) * dy) / (dx * dx + dy * dy)))
            best = min(best, math.hypot(ax + t * dx - x, ay + t * dy - y))
        worst = max(worst, best)
    assert worst < 0.1, worst
    assert len(items) < 600  # fits ArduPilot SITL's store (600 items taken, 700 refused, measured)


def test_sampling_adds_points_where_the_path_bends() -> None:
    m = load("paper")
    lo, hi = m.theta_start(), m.theta_end()
    th = sample_path(m.path.path, lo, hi)
    gaps = [b - a for a, b in itertools.pairwise(th)]
    assert th[0] == lo and th[-1] == hi and all(g > 0 for g in gaps)
    assert max(gaps) >= 4 * min(gaps)  # gentle stretches get long chords, the 15.6 m bends short ones
