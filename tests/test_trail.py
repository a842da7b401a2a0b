"""SmartRTL's trail (autopilot/trail.py): a point each ACCURACY_M, loops cut where the boat came back, a full trail
simplified and, where it cannot be, lost; the way home is the trail backwards, to home."""

from __future__ import annotations

import itertools
import math

from autopilot.trail import ACCURACY_M, MAX_POINTS, Trail, simplify


def test_a_point_each_two_metres_and_the_way_home_is_the_trail_backwards() -> None:
    t = Trail()
    assert t.way_home(5.0, 5.0) is None  # no home, no trail
    t.start(0.0, 0.0)
    for k in range(1, 101):  # 50 m north at 0.5 m a state
        t.add(0.5 * k, 0.0)
    assert len(t.points) == 26 and all(math.dist(a, b) == ACCURACY_M for a, b in itertools.pairwise(t.points))
    way = t.way_home(50.3, 0.0)
    assert way[0] == (50.3, 0.0) and way[-1] == (0.0, 0.0)
    assert [p[0] for p in way[1:]] == sorted((p[0] for p in way[1:]), reverse=True)
    assert all(math.dist(a, b) >= 0.25 * ACCURACY_M for a, b in itertools.pairwise(way))


def test_a_loop_the_boat_closes_is_cut_from_the_way_home() -> None:
    t = Trail()
    t.start(0.0, 0.0)
    for k in range(1, 31):  # 30 m east, round a 10 m circle back to (30, 0), then 10 m on east
        t.add(float(k), 0.0)
    for k in range(1, 64):
        a = k * 0.1
        t.add(30.0 + 10.0 * math.sin(a), 10.0 - 10.0 * math.cos(a))
    for k in range(1, 11):
        t.add(30.0 + k, 0.0)
    assert max(p[1] for p in t.points) < ACCURACY_M  # the circle is gone: east and back along the line
    way = t.way_home(40.0, 0.0)
    assert sum(math.dist(a, b) for a, b in itertools.pairwise(way)) < 45.0  # not the 63 m round the circle


def test_a_full_trail_is_simplified_and_one_that_cannot_be_is_lost() -> None:
    t = Trail()
    t.start(0.0, 0.0)
    for k in range(1, 2 * MAX_POINTS):  # a straight 1.2 km: simplified to its ends as it fills
        t.add(2.0 * k, 0.0)
    assert t.lost is None and len(t.points) < MAX_POINTS
    assert simplify([(0.0, 0.0), (1.0, 0.1), (2.0, 0.0)], 0.5) == [(0.0, 0.0), (2.0, 0.0)]
    z = Trail()
    z.start(0.0, 0.0)
    for k in range(1, MAX_POINTS + 10):  # a zigzag 6 m wide: nothing within 2 m to drop
        z.add(3.0 * k, 6.0 * (k % 2))
    assert z.lost is not None and "did not simplify" in z.lost and z.way_home(1.0, 1.0) is None
    z.start(5.0, 5.0)  # a new home: a new trail
    assert z.lost is None and z.way_home(9.0, 5.0) == [(9.0, 5.0), (5.0, 5.0)]
