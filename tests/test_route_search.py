"""experiments/route_search.py's exact searches: the wall-clear shortest route and REM's best chain."""

import itertools
import sys
from pathlib import Path

import numpy as np
import pytest

from sims.tasks import load_task

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
import route_search  # noqa: E402  (a script, beside plan_routes.py, not a package)
from plan_routes import leg_clear  # noqa: E402


@pytest.fixture(scope="module")
def pusher_1():
    return load_task("pusher_1")


def grid(low, high, step=0.02):
    xs, ys = np.arange(low[0], high[0] + 1e-9, step), np.arange(low[1], high[1] + 1e-9, step)
    return np.array([(x, y) for x in xs for y in ys])


def test_route_goes_around_the_u_and_is_the_shortest(pusher_1):
    radius = pusher_1.movable_objects[0].footprint_radius
    cells = grid((-0.3, -0.2), (0.15, 0.25))
    free = np.array([not any(o.contains_xy(x, y, radius) for o in pusher_1.obstacles) for x, y in cells])
    graph = route_search.HopGraph(cells[free], pusher_1.obstacles, radius, max_hop=0.3)
    start, goal = np.array([-0.075, 0.03]), np.array([-0.075, 0.2])
    assert graph.route(start, goal, max_hops=1) is None  # the straight push runs into the closed wall
    route = graph.route(start, goal, max_hops=6)
    points = [start, *graph.cells[route], goal]
    assert all(leg_clear(a, b, pusher_1.obstacles, radius) for a, b in zip(points, points[1:]))
    assert min(p[1] for p in points) < -0.015 - radius  # out through the opening
    length = sum(np.linalg.norm(b - a) for a, b in zip(points, points[1:]))
    assert length < 0.6  # around one side, not a detour: the shortest way on this grid is 0.55 m
    assert graph.route(start, goal, max_hops=3) is None  # the way around needs 4 legs of at most 0.3 m
    assert graph.route(start, goal, max_hops=4) is not None


def test_best_chain_is_the_brute_force_optimum():
    rng = np.random.default_rng(0)
    nodes = rng.normal(size=(7, 3)).astype(np.float32)
    weights = rng.uniform(0.5, 2.0, size=3)

    def reachability(a, b):  # every value above the planner's floor, so clipping changes nothing
        return np.exp(-0.2 * np.abs((b - a) * weights).sum(axis=1))

    start, goal = np.zeros(3, np.float32), np.full(3, 2.0, np.float32)
    plan, score = route_search.best_chain(reachability, start, goal, nodes, 3)
    best = max(itertools.product(range(len(nodes)), repeat=3),
               key=lambda c: np.log(reachability(np.stack([start, *nodes[list(c)]]),
                                                 np.stack([*nodes[list(c)], goal]))).sum())
    np.testing.assert_array_equal(plan, nodes[list(best)])
    chain = np.stack([start, *plan, goal])
    assert score == pytest.approx(float(np.log(reachability(chain[:-1], chain[1:])).sum()), rel=1e-5)
