"""Scripted experts for the replan-bench tasks: privileged simulator state in, actions out.

    policy = expert_for(env)                 # picks the expert from the task file
    obs, info = env.reset(seed=0)
    policy.reset()                           # once per episode
    action = policy(obs)                     # np.float32 in [-1, 1], shape env.action_space.shape
    results = evaluate_expert(env, seeds=range(30))   # [{seed, success, final_distance, steps}]

The experts never look at images. They read the GoalEnv's privileged accessors
(``env.ee_position()``, ``env.object_position(name)``, ``env.ee_target``, ``env.episode.goal``,
``env.scene``) and are generic over task files of their kind, so a new YAML gets an expert:

- :class:`ReachExpert` (``goal.target: ee``): straight to the goal.
- :class:`PushExpert` (planar ``ee_delta_xy`` control, object goals: push, pusher_1, pusher_2):
  the object's path is planned with A* on a 5 mm grid of the workspace (obstacles and other
  objects inflated by the object's radius; a soft cost keeps the path a hand's width off walls
  and the workspace edge, so the end effector fits beside the object) and shortcut to
  waypoints. A closed-loop push controller follows it: d points from the object to a carrot
  5 cm further along the path (pure pursuit). The end effector first goes to the pre-push point
  behind the object, on its own 1 cm grid path (obstacles and objects inflated by the
  fingertips' footprint); if it cannot push along d there (a wall or the workspace edge is in
  the way) it pushes along the nearest turn of d it can, picking the one it reaches soonest.
  Then it pushes along d with a sideways correction that keeps the push line through the
  object's centre. The path is replanned when the object strays from it or stalls.
- :class:`PickPlaceExpert` (``ee_delta_xyz_gripper``): for each placement in order, above the
  cube (open), down, close, lift, above the goal, down, open, up.

Choices:

- An action moves the env's end-effector *target* (``env.ee_target += action * max_step``), so
  the experts steer the target along their plans and read measured positions for decisions (is
  the end effector behind the object? did the cube come up?).
- Pushing is slow (at most half of ``max_step``, less near corners, walls and the goal): the
  arm reaches each new target within a fraction of the control step, so the fingers hit the
  object faster than the commanded speed and kick it a few centimetres ahead.
- With the gripper pointing down, the closed fingertips seen from above are a 1.8 x 2.9 cm
  rectangle (fingers along world y) up to 4.6 cm above the table at ``ee_height: 0.02``; above
  that the fingers widen, so walls in pushing tasks should be at most ~4 cm tall. The hand
  above them is 20 cm wide along the fingers, its underside 3.5 cm above the grasp point.
- Grids are numpy arrays of per-cell costs (``inf`` = blocked); A* and Dijkstra use ``heapq``
  and 8-connected moves. Obstacle distances are computed once per task, objects' each step.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable, Iterable

import numpy as np

# end effector: closed fingertips, half extents (m) in world x, y, plus 1 mm of collision margin
EE_HALF = np.array([0.010, 0.016])
OBJECT_GRID_M = 0.005  # object-path grid resolution
EE_GRID_M = 0.01  # end-effector path grid resolution
HARD_CLEARANCE_M = 0.004  # an object's centre stays this far beyond radius from obstacles
SIDE_ROOM_M = 0.05  # below this gap (object edge to obstacle) object paths pay a soft cost
SOFT_COST = 3.0  # extra cost per metre at zero gap (linear in the gap)
EE_WALL_CLEARANCE_M = 0.012  # fingertips to obstacles, while navigating
EE_OBJECT_CLEARANCE_M = 0.012  # fingertips to objects, while navigating around them
EE_STROKE_CLEARANCE_M = 0.008  # fingertips to obstacles on the final stroke into a push
APPROACH_GAP_M = 0.02  # pre-push point: this far behind contact
DONE_TOL_M = 0.01  # an object is placed within this distance of its goal (success: 0.03)
RESUME_TOL_M = 0.02  # ... and is pushed again if it drifts beyond this


# ------------------------------------------------------------------------------------------------
# Planar geometry and grids
# ------------------------------------------------------------------------------------------------
def obstacle_distance(obstacle, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Planar distance (m) from points to an obstacle's footprint, 0 inside (vectorised
    :meth:`sims.scene.Obstacle.contains_xy`: ``contains_xy(x, y, m)`` iff distance < m or inside)."""
    dx, dy = x - obstacle.pose.p[0], y - obstacle.pose.p[1]
    if obstacle.shape != "box":
        return np.maximum(np.hypot(dx, dy) - obstacle.radius, 0.0)
    w, qx, qy, qz = obstacle.pose.q
    yaw = math.atan2(2 * (w * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
    c, s = math.cos(-yaw), math.sin(-yaw)
    lx, ly = c * dx - s * dy, s * dx + c * dy
    ox = np.maximum(np.abs(lx) - obstacle.half_size[0], 0.0)
    oy = np.maximum(np.abs(ly) - obstacle.half_size[1], 0.0)
    return np.hypot(ox, oy)


def obstacles_distance(obstacles, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    out = np.full(np.shape(x), np.inf)
    for obstacle in obstacles:
        out = np.minimum(out, obstacle_distance(obstacle, x, y))
    return out


def rectangle_distance(x, y, half, px, py) -> np.ndarray:
    """Distance from the point (px, py) to axis-aligned rectangles of half extents ``half`` at (x, y)."""
    return np.hypot(np.maximum(np.abs(x - px) - half[0], 0.0), np.maximum(np.abs(y - py) - half[1], 0.0))


def support(direction: np.ndarray, half=EE_HALF) -> float:
    """How far the end-effector rectangle reaches along a unit ``direction``."""
    return float(half[0] * abs(direction[0]) + half[1] * abs(direction[1]))


class Grid:
    """Cell centres covering a planar box: cell (i, j) sits at ``low + res * (i, j)``."""

    def __init__(self, low, high, res: float):
        self.low, self.res = np.asarray(low, dtype=np.float64), res
        self.shape = tuple(int(round((h - lo) / res)) + 1 for lo, h in zip(low, high))
        xs = self.low[0] + res * np.arange(self.shape[0])
        ys = self.low[1] + res * np.arange(self.shape[1])
        self.x, self.y = np.meshgrid(xs, ys, indexing="ij")

    def cell(self, xy) -> tuple[int, int]:
        i, j = np.round((np.asarray(xy) - self.low) / self.res).astype(int)
        return int(np.clip(i, 0, self.shape[0] - 1)), int(np.clip(j, 0, self.shape[1] - 1))

    def point(self, cell) -> np.ndarray:
        return self.low + self.res * np.asarray(cell, dtype=np.float64)

    def lookup(self, cost: np.ndarray, points: np.ndarray) -> np.ndarray:
        """Cost of the cells holding ``points`` (N, 2); points off the grid are blocked."""
        ij = np.round((points - self.low) / self.res).astype(int)
        inside = (ij >= 0).all(axis=1) & (ij[:, 0] < self.shape[0]) & (ij[:, 1] < self.shape[1])
        out = np.full(len(points), np.inf)
        out[inside] = cost[ij[inside, 0], ij[inside, 1]]
        return out

    def segment_cost(self, cost: np.ndarray, a, b) -> float:
        """Cost of moving along the straight segment a -> b: its length times ``1 + cost``
        averaged over the cells it crosses (``inf`` if it crosses a blocked cell)."""
        n = max(2, int(math.dist(a, b) / (0.5 * self.res)) + 1)
        t = np.linspace(0.0, 1.0, n)[:, None]
        c = self.lookup(cost, np.asarray(a) * (1 - t) + np.asarray(b) * t)
        return math.dist(a, b) * (1.0 + float(c.mean())) if np.isfinite(c).all() else math.inf


_MOVES = [(di, dj, math.hypot(di, dj)) for di in (-1, 0, 1) for dj in (-1, 0, 1) if di or dj]


def search(cost: np.ndarray, start: tuple[int, int], goal=None, goals=()):
    """Cheapest 8-connected cell paths from ``start``: A* until ``goal``, or Dijkstra until every
    cell of ``goals`` is settled (all reachable cells if it is empty). Entering a cell costs the
    step's length (in cells) times ``1 + cost[cell]``; ``inf`` blocks. Returns (cost-to-come,
    parent) dicts by cell."""
    nx, ny = cost.shape
    c = cost.tolist()
    best, parent = {start: 0.0}, {start: None}
    heap = [(0.0, 0.0, start)]
    pending = set(goals)
    while heap:
        _, g, cell = heapq.heappop(heap)
        if g > best[cell]:
            continue
        pending.discard(cell)
        if cell == goal or (goals and not pending):
            break
        i, j = cell
        for di, dj, length in _MOVES:
            ni, nj = i + di, j + dj
            if 0 <= ni < nx and 0 <= nj < ny and c[ni][nj] != math.inf:
                ng = g + length * (1.0 + c[ni][nj])
                if ng < best.get((ni, nj), math.inf):
                    best[(ni, nj)], parent[(ni, nj)] = ng, cell
                    h = 0.0 if goal is None else math.hypot(ni - goal[0], nj - goal[1])  # admissible
                    heapq.heappush(heap, (ng + h, ng, (ni, nj)))
    return best, parent


def cell_path(parent: dict, cell) -> list[tuple[int, int]]:
    path = []
    while cell is not None:
        path.append(cell)
        cell = parent[cell]
    return path[::-1]


def nearest_free(cost: np.ndarray, cell: tuple[int, int]) -> tuple[int, int] | None:
    if np.isfinite(cost[cell]):
        return cell
    free = np.argwhere(np.isfinite(cost))
    if len(free) == 0:
        return None
    k = int(np.argmin(((free - np.asarray(cell)) ** 2).sum(axis=1)))
    return int(free[k, 0]), int(free[k, 1])


def shortcut(grid: Grid, cost: np.ndarray, cells: list[tuple[int, int]], goal_xy) -> list[np.ndarray]:
    """A cell path as waypoints (after its start): a cell is dropped while the straight segment
    from the last waypoint costs no more than the grid path it replaces. Ends at ``goal_xy``
    itself when the path ends in its cell."""
    points = [grid.point(c) for c in cells]
    walked = np.concatenate([[0.0], np.cumsum([math.dist(a, b) * (1.0 + cost[c])
                                               for a, b, c in zip(points, points[1:], cells[1:])])])
    waypoints, anchor = [], 0
    for j in range(2, len(points)):
        if grid.segment_cost(cost, points[anchor], points[j]) > 1.01 * (walked[j] - walked[anchor]) + 1e-3:
            anchor = j - 1
            waypoints.append(points[anchor])
    end_here = grid.cell(goal_xy) == cells[-1]
    waypoints.append(np.asarray(goal_xy, dtype=np.float64) if end_here else points[-1])
    return waypoints


def plan(grid: Grid, cost: np.ndarray, start_xy, goal_xy) -> list[np.ndarray] | None:
    """A* from start to goal (each moved to the nearest free cell if blocked), as waypoints."""
    start, goal = nearest_free(cost, grid.cell(start_xy)), nearest_free(cost, grid.cell(goal_xy))
    if start is None or goal is None:
        return None
    _, parent = search(cost, start, goal)
    return shortcut(grid, cost, cell_path(parent, goal), goal_xy) if goal in parent else None


def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v / n if n > 1e-9 else np.zeros_like(v)


def _action(delta: np.ndarray, max_step: float, dim: int, extra=()) -> np.ndarray:
    a = np.zeros(dim, dtype=np.float32)
    a[: len(delta)] = np.clip(delta / max_step, -1.0, 1.0)
    a[len(delta) : len(delta) + len(extra)] = extra
    return a


def _toward(target_now: np.ndarray, point: np.ndarray, speed: float) -> np.ndarray:
    """Target displacement toward ``point``, at most ``speed`` long."""
    delta = point - target_now
    n = float(np.linalg.norm(delta))
    return delta if n <= speed else delta * (speed / n)


# ------------------------------------------------------------------------------------------------
# Experts
# ------------------------------------------------------------------------------------------------
class ReachExpert:
    """Move the end-effector target straight to the goal, then hold."""

    def __init__(self, env):
        self.env = env

    def reset(self) -> None:
        pass

    def __call__(self, obs) -> np.ndarray:
        env = self.env
        step = env.scene.robot.max_step
        goal = np.asarray(env.episode.goal[0][:2], dtype=np.float64)
        return _action(_toward(env.ee_target[:2], goal, step), step, env.action_space.shape[0])


class PushExpert:
    """A* path for each goal object, and a closed-loop pusher that follows it.

    The objects of ``goal.placements`` are pushed one at a time, in order (the others count as
    obstacles); an object within ``DONE_TOL_M`` of its goal is left alone unless it drifts away
    again. The object follows its path by pure pursuit: d points from the object to a carrot
    ``LOOKAHEAD_M`` further along the path, so it converges back onto the path after a bump.
    Modes: ``approach`` (end effector to the pre-push point behind the object, around it) and
    ``push`` (along d, with a sideways correction onto the line through the object's centre)."""

    PUSH_SPEED = 0.5  # fraction of max_step while pushing: each hit kicks the object ahead
    MIN_SPEED = 0.2  # ... down to this near corners and the goal, so the object stops there
    CREEP_SPEED = 0.15  # ... and never below this, even next to walls or when nudging sideways
    GAP_SPEED = 0.25  # fraction of max_step while closing the gap to the object in push mode
    SLOW_RADIUS_M = 0.08  # pushing slows down inside this distance of a corner or the goal
    NAV_SPEED = 1.0  # fraction of max_step while navigating
    LATERAL_GAIN = 0.6
    MAX_LEAD_M = 0.03  # the target never runs further than this ahead of the measured end effector
    LOOKAHEAD_M = 0.05  # pure-pursuit carrot distance along the object's path
    STRAY_M = 0.03  # replan when the object is this far off its path ...
    STALL_STEPS = 40  # ... or has made no progress along it for this many pushing steps
    CORNER_DEG = 30.0  # a turn sharper than this is a corner (slow down, reposition)
    GOOD_ENOUGH = 0.6  # of success_radius: stop here unless already pushing straight at the goal
    TURN_COST_M = 0.003  # choosing where to push from: 1 degree of turn weighs as 3 mm of travel
    NUDGE_STEPS = 8  # a push turned 30 degrees or more from the path is re-chosen after this

    def __init__(self, env):
        self.env, scene = env, env.scene
        self.max_step = scene.robot.max_step
        ws = scene.robot.workspace
        low, high = np.array(ws.low[:2]), np.array(ws.high[:2])
        self.names = scene.goal_targets
        self.radius = {o.name: o.footprint_radius for o in scene.objects}
        # object centres: on the workspace (so the end effector can get behind them)
        self.obj_grid = Grid(low, high, OBJECT_GRID_M)
        self.obj_clear = obstacles_distance(scene.obstacles, self.obj_grid.x, self.obj_grid.y)
        # end-effector centres: the fingertip rectangle's distance to obstacles, from samples of it
        self.low, self.high = low, high
        self.obstacles = scene.obstacles
        self.ee_grid = g = Grid(low, high, EE_GRID_M)
        self.ee_walls = np.where(self._ee_wall_clearance(g.x, g.y) < EE_WALL_CLEARANCE_M, np.inf, 0.0)
        self.reset()

    def _ee_wall_clearance(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Distance (m) from the fingertip rectangle centred at (x, y) to the nearest obstacle."""
        out = np.full(np.shape(x), np.inf)
        for ox in np.linspace(-EE_HALF[0], EE_HALF[0], 5):
            for oy in np.linspace(-EE_HALF[1], EE_HALF[1], 9):
                out = np.minimum(out, obstacles_distance(self.obstacles, x + ox, y + oy))
        return out - 0.002  # the samples are 2.5 mm (x) and 4 mm (y) apart on the rectangle

    def reset(self) -> None:
        self.active: str | None = None
        self.path = np.zeros((1, 2))  # the object's path: its position when planned, then waypoints
        self.k = 0  # the path segment the object is on
        self.mode = "approach"
        self.push_dir, self.push_steps = np.zeros(2), 0
        self.best_remaining, self.stall = math.inf, 0
        self.done: set[str] = set()

    # -- costs ------------------------------------------------------------------------------------
    def _positions(self) -> dict[str, np.ndarray]:
        return {name: self.env.object_position(name)[:2] for name in self.radius}

    def _object_cost(self, name: str, positions) -> np.ndarray:
        """Per-cell cost for ``name``'s centre: inf where it would touch an obstacle, another
        object or leave the workspace; a soft cost where the end effector lacks room beside it."""
        r, g = self.radius[name], self.obj_grid
        clear = self.obj_clear.copy()
        for other, (px, py) in positions.items():
            if other != name:
                clear = np.minimum(clear, np.maximum(np.hypot(g.x - px, g.y - py) - self.radius[other], 0.0))
        # the workspace edge is a wall too, set back by the fingertips (the target can reach it)
        lo, hi = g.low, g.low + g.res * (np.array(g.shape) - 1)
        edge = np.minimum.reduce([g.x - lo[0], hi[0] - g.x, g.y - lo[1], hi[1] - g.y])
        cost = SOFT_COST * np.clip(1.0 - (np.minimum(clear, edge + EE_HALF[0]) - r) / SIDE_ROOM_M, 0.0, 1.0)
        cost[(clear < r + HARD_CLEARANCE_M) | (edge < r)] = np.inf
        return cost

    def _ee_cost(self, positions) -> np.ndarray:
        """Per-cell cost for the end effector's centre: inf near obstacles and objects."""
        g, cost = self.ee_grid, self.ee_walls.copy()
        for name, (px, py) in positions.items():
            near = rectangle_distance(g.x, g.y, EE_HALF, px, py) < self.radius[name] + EE_OBJECT_CLEARANCE_M
            cost[near] = np.inf
        return cost

    # -- the object's path ------------------------------------------------------------------------
    def _replan(self, p: np.ndarray, goal: np.ndarray, object_cost: np.ndarray) -> None:
        waypoints = plan(self.obj_grid, object_cost, p, goal) or [goal]
        self.path = np.array([p, *waypoints])
        self.k, self.best_remaining, self.stall = 0, math.inf, 0

    def _track(self, p: np.ndarray):
        """Project the object onto its path (segments k..k+2, never backwards) and return the
        carrot, the path length left, the distance to the next corner or the goal, and how far
        the object is off the path."""
        path = self.path
        if len(path) < 2:
            return path[-1], 0.0, 0.0, 0.0
        best = None
        for j in range(self.k, min(self.k + 3, len(path) - 1)):
            a, seg = path[j], path[j + 1] - path[j]
            t = float(np.clip((p - a) @ seg / max(seg @ seg, 1e-12), 0.0, 1.0))
            off = float(np.linalg.norm(p - (a + t * seg)))
            if best is None or off <= best[0] + 1e-9:  # ties go to the later segment
                best = (off, j, t)
        off, self.k, t = best
        lengths = np.linalg.norm(np.diff(path, axis=0), axis=1)
        to_vertex = (1.0 - t) * lengths[self.k]
        remaining = to_vertex + float(lengths[self.k + 1 :].sum())
        slow_distance = remaining
        u = _unit(path[self.k + 1] - path[self.k])
        for j in range(self.k + 1, len(path) - 1):  # the next corner: the path has turned enough
            v = _unit(path[j + 1] - path[j])
            if math.degrees(math.acos(float(np.clip(u @ v, -1.0, 1.0)))) > self.CORNER_DEG:
                slow_distance = to_vertex + float(lengths[self.k + 1 : j].sum())
                break
        # walk LOOKAHEAD_M along the path from the object's projection
        point, left, j = path[self.k] + t * (path[self.k + 1] - path[self.k]), self.LOOKAHEAD_M, self.k
        while j < len(path) - 1:
            step = float(np.linalg.norm(path[j + 1] - point))
            if left <= step:
                return point + (path[j + 1] - point) * (left / max(step, 1e-12)), remaining, slow_distance, off
            left, point, j = left - step, path[j + 1], j + 1
        return path[-1], remaining, slow_distance, off

    def _pushable(self, name, p, directions: np.ndarray, positions) -> np.ndarray:
        """Which unit ``directions`` (N, 2) the end effector can push ``name`` at ``p`` in: its
        pre-push point must be in the workspace and clear of objects, its stroke from there to
        the object must cross no obstacle, and the object must stay clear of obstacles a little
        further on. Exact geometry, not the grids: a 1 cm cell is too coarse next to a wall."""
        r = self.radius[name]
        contact = r + EE_HALF[0] * np.abs(directions[:, 0]) + EE_HALF[1] * np.abs(directions[:, 1])
        behind = p - directions * (contact + APPROACH_GAP_M)[:, None]
        ok = np.all((behind >= self.low) & (behind <= self.high), axis=1)
        for other, (px, py) in positions.items():
            room = self.radius[other] + (EE_OBJECT_CLEARANCE_M if other != name else 0.5 * APPROACH_GAP_M)
            ok &= rectangle_distance(behind[:, 0], behind[:, 1], EE_HALF, px, py) >= room
        stroke = behind[:, None, :] + np.linspace(0.0, APPROACH_GAP_M, 5)[None, :, None] * directions[:, None, :]
        ok &= self._ee_wall_clearance(stroke[..., 0], stroke[..., 1]).min(axis=1) >= EE_STROKE_CLEARANCE_M
        ahead = p + 0.04 * directions  # a push kicks the object a few cm: keep it off the edge
        ok &= np.all((ahead >= self.low + r) & (ahead <= self.high - r), axis=1)
        ok &= obstacles_distance(self.obstacles, ahead[:, 0], ahead[:, 1]) >= r + HARD_CLEARANCE_M
        return ok

    def _push_directions(self, name, p, carrot, positions) -> list[tuple[np.ndarray, float]]:
        """The directions the end effector can push ``name`` in (see ``_pushable``): the one
        towards the carrot and its turns by up to 90 degrees, with each turn (deg), least first."""
        d = _unit(carrot - p)
        angles = np.array([0, 15, -15, 30, -30, 45, -45, 60, -60, 75, -75, 90, -90], dtype=np.float64)
        c, s = np.cos(np.radians(angles)), np.sin(np.radians(angles))
        directions = np.stack([c * d[0] - s * d[1], s * d[0] + c * d[1]], axis=1)
        ok = self._pushable(name, p, directions, positions)
        return [(directions[i], abs(float(angles[i]))) for i in np.flatnonzero(ok)] or [(d, 180.0)]

    def _pre_push(self, name, p, d) -> np.ndarray:
        return p - d * (self.radius[name] + support(d) + APPROACH_GAP_M)

    def _approach(self, name, p, candidates, target, ee_cost):
        """Choose the push (direction, turn) whose pre-push point the end effector reaches
        soonest (grid path length plus ``TURN_COST_M`` per degree of turn); return it and a
        target step along the path there (straight in once the path is down to its last cell)."""
        g = self.ee_grid
        start = nearest_free(ee_cost, g.cell(target))
        if start is None:
            return candidates[0], np.zeros(2)
        options = []
        for d, turn in candidates:
            behind = self._pre_push(name, p, d)
            options.append((d, turn, behind, nearest_free(ee_cost, g.cell(behind))))
        best, parent = search(ee_cost, start, goals={o[3] for o in options if o[3] is not None})
        scored = []
        for d, turn, behind, cell in options:
            if cell in best:
                length = best[cell] * g.res + float(np.linalg.norm(behind - g.point(cell)))
                scored.append((length + self.TURN_COST_M * turn, (d, turn), behind, cell))
        if not scored:
            return candidates[0], np.zeros(2)
        _, choice, behind, cell = min(scored, key=lambda s: s[0])
        cells = cell_path(parent, cell)
        waypoints = shortcut(g, ee_cost, cells, behind) if len(cells) > 1 else [behind]
        nxt = next((w for w in waypoints if np.linalg.norm(w - target) > 0.004), behind)
        return choice, _toward(target, nxt, self.NAV_SPEED * self.max_step)

    # -- policy -----------------------------------------------------------------------------------
    def _next_object(self, positions, goals) -> str | None:
        for name in self.names:
            distance = float(np.linalg.norm(positions[name] - goals[name]))
            if name in self.done and distance > RESUME_TOL_M:
                self.done.discard(name)
            if name not in self.done and distance < DONE_TOL_M:
                self.done.add(name)
            if name not in self.done:
                return name
        return None

    def __call__(self, obs) -> np.ndarray:
        env, dim = self.env, self.env.action_space.shape[0]
        positions = self._positions()
        goals = {n: np.asarray(row[:2], dtype=np.float64) for n, row in zip(self.names, env.episode.goal)}
        name = self._next_object(positions, goals)
        if name is None:
            return np.zeros(dim, dtype=np.float32)
        p, object_cost = positions[name], self._object_cost(name, positions)
        if name != self.active:
            self.active, self.mode = name, "approach"
            self._replan(p, goals[name], object_cost)
        carrot, remaining, slow_distance, off = self._track(p)
        blocked = self.obj_grid.segment_cost(object_cost, p, carrot) == math.inf
        if off > self.STRAY_M or blocked or self.stall > self.STALL_STEPS:
            self._replan(p, goals[name], object_cost)
            carrot, remaining, slow_distance, off = self._track(p)
        if remaining < self.best_remaining - 0.002:
            self.best_remaining, self.stall = remaining, 0
        elif self.mode == "push":
            self.stall += 1

        candidates = self._push_directions(name, p, carrot, positions)
        close = np.linalg.norm(p - goals[name]) < self.GOOD_ENOUGH * env.scene.goal.success_radius
        if close and (self.mode == "approach" or candidates[0][1] > 0.0):
            self.done.add(name)  # close, and a correction needs repositioning or a sideways push: keep it
            return np.zeros(dim, dtype=np.float32)
        ee, target = env.ee_position()[:2], env.ee_target[:2]
        if self.mode == "push":  # keep pushing the way we were (a sideways nudge only briefly)
            d, turn = max(candidates, key=lambda c: float(c[0] @ self.push_dir))
            if float((env.ee_position()[:2] - p) @ d) > -(self.radius[name] + support(d) + 0.005):
                self.push_steps += 1  # in contact
            if turn >= 30.0 and self.push_steps > self.NUDGE_STEPS:
                self.mode = "approach"  # choose again where to push from
            delta = None
        else:
            (d, turn), delta = self._approach(name, p, candidates, target, self._ee_cost(positions))
        contact = self.radius[name] + support(d)  # centre distance when the fingertips touch
        rel = ee - p
        along = float(rel @ d)
        lateral = rel - along * d
        if self.mode == "push":
            if np.linalg.norm(lateral) > 0.02 or along > -(contact - 0.02) or along < -(contact + 0.05):
                self.mode = "approach"
        elif delta is not None and np.linalg.norm(lateral) < 0.008 and -(contact + 0.03) < along < -(contact - 0.01):
            self.mode, self.push_steps = "push", 0
        if self.mode == "approach" and delta is None:
            (d, turn), delta = self._approach(name, p, candidates, target, self._ee_cost(positions))

        if self.mode == "push":
            self.push_dir = d
            # slow near corners, the goal and walls: each hit kicks the object ahead of the fingers
            crowded = min(float(self.obj_grid.lookup(object_cost, p[None])[0]) / SOFT_COST, 1.0)
            fraction = float(np.clip(slow_distance / self.SLOW_RADIUS_M, self.MIN_SPEED, self.PUSH_SPEED))
            speed = self.max_step * fraction * (1.0 - 0.4 * crowded) * (0.5 if turn >= 30.0 else 1.0)
            touching = along > -(contact + 0.005)  # else close the gap briskly
            speed = max(speed, (self.CREEP_SPEED if touching else self.GAP_SPEED) * self.max_step)
            if float((target - ee) @ d) > self.MAX_LEAD_M:
                speed = 0.0  # blocked or lagging: let the arm catch up
            delta = _toward(np.zeros(2), d * speed - self.LATERAL_GAIN * lateral, max(speed, 0.3 * self.max_step))
        return _action(delta, self.max_step, dim)


class PickPlaceExpert:
    """Grasp-lift-place for each ``goal.placements`` entry, in order.

    Phases: above the cube (open), down to its centre, close, lift, above the goal, a short
    settle, down until the cube nearly rests on its base, open, up. While grasping the target
    tracks the cube's measured position; while placing, the hand goes over the goal itself and
    the cube's offset in the hand is not compensated: along the fingers' axis a held cube can
    sit up to ~2 cm off-centre (Bullet's two finger motors push independently at their force
    limit, so a cube slides between them whenever the hand speeds up or slows down sideways),
    and chasing that offset only moves it again. 2 cm is inside the 3 cm success radius and the
    cube still rests on its base."""

    PHASES = ("above_cube", "descend", "close", "lift", "above_goal", "settle", "lower", "release", "retreat")
    GRASP_STEPS = 6  # closing the fingers
    SETTLE_STEPS = 2  # still above the goal before going down
    RELEASE_STEPS = 4  # opening the fingers
    CARRY_SPEED = 0.7  # fraction of max_step with a cube in the hand

    def __init__(self, env):
        self.env, scene = env, env.scene
        self.max_step = scene.robot.max_step
        self.names = scene.goal_targets
        self.half_height = {o.name: o.half_height for o in scene.objects}
        tallest = max([2 * o.half_height for o in scene.objects], default=0.0)
        top = max([2 * o.half_height for o in scene.objects if o.fixed], default=0.0)
        ceiling = scene.robot.workspace.high[2] - 0.01
        self.carry_z = min(max(top + tallest + 0.05, 0.1), ceiling)  # held cubes clear everything
        self.reset()

    def reset(self) -> None:
        self.index, self.phase, self.timer = 0, "above_cube", 0

    def _next_phase(self) -> None:
        i = self.PHASES.index(self.phase)
        self.timer = 0
        if i + 1 < len(self.PHASES):
            self.phase = self.PHASES[i + 1]
        else:
            self.index, self.phase = self.index + 1, "above_cube"

    def _move(self, point, speed: float, opened: float) -> np.ndarray:
        target = self.env.ee_target
        delta = _toward(target, np.asarray(point, dtype=np.float64), speed * self.max_step)
        return _action(delta, self.max_step, self.env.action_space.shape[0], extra=(opened,))

    def __call__(self, obs) -> np.ndarray:
        env = self.env
        target, ee = env.ee_target, env.ee_position()
        if self.index >= len(self.names):  # all placed: open, up high, hold
            return self._move([*target[:2], self.carry_z], 1.0, 1.0)
        name = self.names[self.index]
        cube = env.object_position(name)
        goal = np.asarray(env.episode.goal[self.index], dtype=np.float64)
        self.timer += 1
        phase = self.phase
        if phase == "above_cube":
            if np.linalg.norm(ee[:2] - cube[:2]) < 0.004 and abs(ee[2] - self.carry_z) < 0.02:
                self._next_phase()
            return self._move([cube[0], cube[1], self.carry_z], 1.0, 1.0)
        if phase == "descend":
            if ee[2] - cube[2] < 0.005:
                self._next_phase()
            return self._move(cube, 1.0, 1.0)
        if phase == "close":
            if self.timer >= self.GRASP_STEPS:
                self._next_phase()
            return self._move(target, 0.0, -1.0)
        if phase == "lift":
            if cube[2] < self.half_height[name] + 0.005 and ee[2] > cube[2] + 0.04:
                self.phase, self.timer = "above_cube", 0  # slipped: grasp again
            elif ee[2] > self.carry_z - 0.015:
                self._next_phase()
            return self._move([*target[:2], self.carry_z], self.CARRY_SPEED, -1.0)
        if phase == "above_goal":
            if np.linalg.norm(ee[:2] - goal[:2]) < 0.004:
                self._next_phase()
            return self._move([*goal[:2], self.carry_z], self.CARRY_SPEED, -1.0)
        if phase == "settle":
            if self.timer >= self.SETTLE_STEPS:
                self._next_phase()
            return self._move(target, 0.0, -1.0)
        if phase == "lower":  # until the held cube is 4 mm above its resting height
            if cube[2] - goal[2] < 0.006 or self.timer > 40:
                self._next_phase()
            return self._move([*goal[:2], goal[2] + (ee[2] - cube[2]) + 0.004], self.CARRY_SPEED, -1.0)
        if phase == "release":
            if self.timer >= self.RELEASE_STEPS:
                self._next_phase()
            return self._move(target, 0.0, 1.0)
        if ee[2] > goal[2] + 0.06:  # retreat: straight up, open
            self._next_phase()
        return self._move([*target[:2], self.carry_z], 1.0, 1.0)


def expert_for(env) -> Callable[[dict], np.ndarray]:
    """The scripted expert for ``env``'s task, chosen from its task file (not its name)."""
    scene = env.unwrapped.scene if hasattr(env, "unwrapped") else env.scene
    env = env.unwrapped if hasattr(env, "unwrapped") else env
    if scene.goal.target == "ee":
        return ReachExpert(env)
    if scene.robot.control == "ee_delta_xy":
        return PushExpert(env)
    return PickPlaceExpert(env)


def evaluate_expert(
    env,
    seeds: Iterable[int],
    policy: Callable[[dict], np.ndarray] | None = None,
    on_episode: Callable[[dict], None] | None = None,
) -> list[dict]:
    """Run one episode per seed (``env.reset(seed=s)``) to the end of the horizon.

    Success is the env's ``is_success`` at the last step, so the object must still be at its
    goal when time runs out. Returns one dict per seed: ``seed``, ``success``,
    ``final_distance`` (largest planar target-goal distance, m) and ``steps``."""
    policy = policy or expert_for(env)
    results = []
    for seed in seeds:
        obs, info = env.reset(seed=int(seed))
        if hasattr(policy, "reset"):
            policy.reset()
        steps = 0
        while True:
            obs, _, terminated, truncated, info = env.step(policy(obs))
            steps += 1
            if terminated or truncated:
                break
        result = {"seed": int(seed), "success": bool(info["is_success"]),
                  "final_distance": float(info["object_goal_distance"]), "steps": steps}
        results.append(result)
        if on_episode is not None:
            on_episode(result)
    return results
