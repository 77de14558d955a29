"""Task scenes: the simulator-agnostic YAML schema, parsed once into typed, frozen objects.

A task file (``tasks/*.yaml``) describes a table-top scene in explicit units: metres, seconds,
degrees, RGBA in 0..1, quaternions wxyz, the table top at z = 0, joints by name. Everything a
backend needs is here and nothing backend-specific is; ``sims/pybullet_backend.py`` and
``sims/sapien_backend.py`` compile a :class:`Scene` into their simulator.

Every error in a file is reported as one :class:`SceneError` naming the file, the key path
(``objects[0].radius``) and what was expected. Semantic checks (goal region inside an obstacle,
duplicate names, ...) are made here too, so a backend never sees a half-valid scene.
"""

from __future__ import annotations

import hashlib
import math
import re
from pathlib import Path
from typing import Annotated, Literal

import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    StrictBool,
    StrictInt,
    ValidationError,
    field_validator,
    model_validator,
)

MAX_FILE_BYTES = 1_000_000
MAX_YAML_ALIASES = 64

Vec2 = tuple[float, float]
Vec3 = tuple[float, float, float]
Rgba = tuple[
    Annotated[float, Field(ge=0, le=1)],
    Annotated[float, Field(ge=0, le=1)],
    Annotated[float, Field(ge=0, le=1)],
    Annotated[float, Field(ge=0, le=1)],
]
Positive = Annotated[float, Field(gt=0)]
PositiveVec3 = tuple[Positive, Positive, Positive]


class SceneError(ValueError):
    """A task file is malformed. ``str(err)`` is the one message a user sees."""

    def __init__(self, source: str, key_path: str, problem: str):
        self.source, self.key_path, self.problem = source, key_path, problem
        where = f"{source}: {key_path}" if key_path else source
        super().__init__(f"{where}: {problem}")


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=False)


class Physics(_Strict):
    dt: Positive = Field(description="integrator step in seconds, identical in both backends")
    substeps: Annotated[StrictInt, Field(ge=1, le=1000)] = Field(description="physics steps per control step")
    gravity: Vec3 = (0.0, 0.0, -9.81)

    @model_validator(mode="after")
    def _integer_rates(self):
        # ManiSkill takes integer sim and control frequencies (Hz); keep both backends on the same clock.
        sim_hz = 1.0 / self.dt
        if abs(sim_hz - round(sim_hz)) > 1e-6:
            raise ValueError(f"1/dt must be a whole number of Hz (got {sim_hz:.4f} Hz)")
        return self

    @property
    def sim_freq(self) -> int:
        return round(1.0 / self.dt)

    @property
    def control_dt(self) -> float:
        return self.dt * self.substeps


class Workspace(_Strict):
    """Axis-aligned box (metres, world frame) the end-effector target is clipped to."""

    low: Vec3
    high: Vec3

    @model_validator(mode="after")
    def _ordered(self):
        if any(lo >= hi for lo, hi in zip(self.low, self.high)):
            raise ValueError("workspace.low must be below workspace.high on every axis")
        return self


class Robot(_Strict):
    model: Literal["panda"] = "panda"
    variant: Literal["light", "full"] = Field(
        "light", description="light: collision meshes as flat-coloured visuals (fast); full: stock meshes"
    )
    base: Vec3 = Field(description="base position in metres, world frame")
    init_qpos: dict[str, float] = Field(description="initial joint positions in radians / metres, by name")
    control: Literal["ee_delta_xy", "ee_delta_xyz_gripper"]
    max_step: Positive = Field(description="metres the end-effector target moves per control step at |a|=1")
    ee_height: Annotated[float, Field(ge=0)] = Field(description="end-effector height (m) for planar control")
    ee_start: Vec2 = Field(description="end-effector xy (m) at the start of each episode")
    gripper: Literal["closed", "open"] = "closed"
    workspace: Workspace

    @field_validator("init_qpos")
    @classmethod
    def _known_joints(cls, qpos: dict[str, float]) -> dict[str, float]:
        known = {f"panda_joint{i}" for i in range(1, 8)} | {"panda_finger_joint1", "panda_finger_joint2"}
        unknown = sorted(set(qpos) - known)
        if unknown:
            raise ValueError(f"unknown joint(s) {unknown}; the Panda's joints are {sorted(known)}")
        return qpos


class Table(_Strict):
    size: PositiveVec3 = Field(description="full extents in metres; the top is at z = 0")
    center: Vec2 = (0.0, 0.0)
    rgba: Rgba = (0.8, 0.8, 0.8, 1.0)


class UniformXY(_Strict):
    low: Vec2
    high: Vec2

    @model_validator(mode="after")
    def _ordered(self):
        if any(lo > hi for lo, hi in zip(self.low, self.high)):
            raise ValueError("uniform.low must not exceed uniform.high")
        return self


class Sampler(_Strict):
    uniform: UniformXY
    yaw_deg: tuple[float, float] = (0.0, 0.0)


class Pose(_Strict):
    p: Vec3
    q: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)

    @field_validator("q")
    @classmethod
    def _unit(cls, q):
        n = math.sqrt(sum(c * c for c in q))
        if not 0.99 < n < 1.01:
            raise ValueError(f"quaternion (wxyz) must have unit norm, got norm {n:.3f}")
        return tuple(c / n for c in q)


class _Shape(_Strict):
    name: Annotated[str, Field(pattern=r"^[a-z][a-z0-9_]*$")]
    shape: Literal["box", "cylinder", "sphere"]
    half_size: PositiveVec3 | None = None
    radius: Positive | None = None
    height: Positive | None = None
    rgba: Rgba

    @model_validator(mode="after")
    def _dimensions_match_shape(self):
        need = {"box": {"half_size"}, "cylinder": {"radius", "height"}, "sphere": {"radius"}}[self.shape]
        given = {k for k in ("half_size", "radius", "height") if getattr(self, k) is not None}
        if need - given:
            raise ValueError(f"a {self.shape} needs {sorted(need - given)}")
        if given - need:
            raise ValueError(f"a {self.shape} does not take {sorted(given - need)}")
        return self

    @property
    def half_height(self) -> float:
        if self.shape == "box":
            return self.half_size[2]
        if self.shape == "cylinder":
            return self.height / 2
        return self.radius

    @property
    def footprint_radius(self) -> float:
        """Radius of the smallest vertical cylinder containing the shape (m)."""
        if self.shape == "box":
            return math.hypot(self.half_size[0], self.half_size[1])
        return self.radius


class SceneObject(_Shape):
    """A movable body (or, with ``fixed``, a static one whose pose is sampled per episode)."""

    mass: Positive = 0.1
    friction: Annotated[float, Field(ge=0)] = 0.5
    fixed: StrictBool = False
    init: Sampler


class Obstacle(_Shape):
    """A static body at a fixed pose (walls, blocks)."""

    pose: Pose
    friction: Annotated[float, Field(ge=0)] = 0.5

    @property
    def planar_extent(self) -> tuple[float, float]:
        """Half the width and depth (m) of the axis-aligned box holding the footprint, rotation included."""
        if self.shape != "box":
            return self.radius, self.radius
        w, qx, qy, qz = self.pose.q
        yaw = math.atan2(2 * (w * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
        c, s = abs(math.cos(yaw)), abs(math.sin(yaw))
        hx, hy = self.half_size[0], self.half_size[1]
        return c * hx + s * hy, s * hx + c * hy

    def contains_xy(self, x: float, y: float, margin: float = 0.0) -> bool:
        """Is the planar point inside the obstacle's footprint inflated by ``margin`` (m)?"""
        dx, dy = x - self.pose.p[0], y - self.pose.p[1]
        if self.shape == "box":
            w, qx, qy, qz = self.pose.q
            yaw = math.atan2(2 * (w * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
            c, s = math.cos(-yaw), math.sin(-yaw)
            lx, ly = c * dx - s * dy, s * dx + c * dy
            ox = max(abs(lx) - self.half_size[0], 0.0)
            oy = max(abs(ly) - self.half_size[1], 0.0)
            return math.hypot(ox, oy) < margin or (abs(lx) <= self.half_size[0] and abs(ly) <= self.half_size[1])
        return math.hypot(dx, dy) < self.radius + margin


class GoalPlacement(_Strict):
    """Where one object must end up: a sampled region, or on top of another (fixed) object."""

    object: str
    sample: Sampler | None = None
    on: str | None = None

    @model_validator(mode="after")
    def _one_source(self):
        if (self.sample is None) == (self.on is None):
            raise ValueError("give exactly one of 'sample' (a region) or 'on' (an object name)")
        return self


class Goal(_Strict):
    target: Literal["objects", "ee"] = Field(
        "objects", description="objects: object positions are the goal; ee: the end-effector's (reach)"
    )
    placements: list[GoalPlacement] = Field(default_factory=list)
    ee_sample: Sampler | None = None
    space: Literal["xy", "xyz"] = "xy"
    success_radius: Positive = Field(0.03, description="planar object-goal distance (m) for success")
    z_tolerance: Positive = Field(0.015, description="height tolerance (m), used when space is xyz")
    min_start_distance: Annotated[float, Field(ge=0)] = 0.1
    must_go_around_obstacle: StrictBool = Field(
        False, description="reject goals whose straight path from the start is free of obstacles"
    )


class Camera(_Strict):
    position: Vec3
    look_at: Vec3
    up: Vec3 = (1.0, 0.0, 0.0)
    vfov_deg: Annotated[float, Field(gt=1, lt=170)]
    width: Annotated[StrictInt, Field(ge=8, le=1024)] = 64
    height: Annotated[StrictInt, Field(ge=8, le=1024)] = 64
    near: Positive = 0.05
    far: Positive = 5.0


class Light(_Strict):
    direction: Vec3
    color: Vec3 = (1.0, 1.0, 1.0)


class Lighting(_Strict):
    ambient: Vec3 = (0.4, 0.4, 0.4)
    directional: list[Light] = Field(default_factory=lambda: [Light(direction=(0.3, 0.2, -1.0))])


class Scene(_Strict):
    name: Annotated[str, Field(pattern=r"^[a-z][a-z0-9_]*$")]
    description: Annotated[str, Field(min_length=1, max_length=200)]
    horizon: Annotated[StrictInt, Field(ge=1, le=100_000)] = Field(description="control steps per episode")
    physics: Physics
    robot: Robot
    table: Table
    objects: list[SceneObject] = Field(default_factory=list)
    obstacles: list[Obstacle] = Field(default_factory=list)
    goal: Goal
    camera: Camera
    lighting: Lighting = Field(default_factory=Lighting)

    # --- derived quantities used by every backend -------------------------------------------
    def object(self, name: str) -> SceneObject:
        return next(o for o in self.objects if o.name == name)

    @property
    def movable_objects(self) -> list[SceneObject]:
        return [o for o in self.objects if not o.fixed]

    @property
    def action_dim(self) -> int:
        return 2 if self.robot.control == "ee_delta_xy" else 4

    def obstacle_bounds(self, margin: float = 0.0) -> tuple[tuple[float, float], tuple[float, float]] | None:
        """The planar (low, high) corners of the axis-aligned box holding every obstacle's footprint,
        grown by ``margin`` (m); None without obstacles. With an object's radius as the margin, an
        object centre outside it touches no obstacle (in ``pusher_1``: the puck is out of the U)."""
        if not self.obstacles:
            return None
        low = [min(o.pose.p[i] - o.planar_extent[i] for o in self.obstacles) - margin for i in (0, 1)]
        high = [max(o.pose.p[i] + o.planar_extent[i] for o in self.obstacles) + margin for i in (0, 1)]
        return (low[0], low[1]), (high[0], high[1])

    @property
    def goal_dim_per_target(self) -> int:
        return 2 if self.goal.space == "xy" else 3

    @property
    def goal_targets(self) -> list[str]:
        """Names whose positions form achieved_goal, in order ('ee' for reach tasks)."""
        return ["ee"] if self.goal.target == "ee" else [p.object for p in self.goal.placements]


# --------------------------------------------------------------------------------------------
# Loading
# --------------------------------------------------------------------------------------------
class _GuardedLoader(yaml.SafeLoader):
    """SafeLoader that refuses alias bombs (billion laughs) by capping alias use, and reads only
    true/false as booleans (YAML 1.2): in YAML 1.1 a bare ``on:`` key, as in ``{object: cube_a,
    on: base_a}``, would silently become the boolean True."""

    def __init__(self, stream):
        super().__init__(stream)
        self._aliases_seen = 0

    def compose_node(self, parent, index):
        if self.check_event(yaml.AliasEvent):
            self._aliases_seen += 1
            if self._aliases_seen > MAX_YAML_ALIASES:
                raise yaml.YAMLError(
                    f"more than {MAX_YAML_ALIASES} YAML aliases (*ref); refusing a possible alias bomb"
                )
        return super().compose_node(parent, index)


_GuardedLoader.yaml_implicit_resolvers = {
    first: [(tag, regexp) for tag, regexp in resolvers if tag != "tag:yaml.org,2002:bool"]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
}
_GuardedLoader.add_implicit_resolver(
    "tag:yaml.org,2002:bool", re.compile(r"^(?:true|True|TRUE|false|False|FALSE)$"), list("tTfF")
)


def _key_path(loc: tuple) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif part not in ("function-after", "function-before") and not str(part).startswith("function-"):
            out += ("." if out else "") + str(part)
    return out


def _friendly(err: dict) -> str:
    kind, msg = err["type"], err["msg"]
    if kind == "missing":
        return "required key is missing"
    if kind == "extra_forbidden":
        return "unknown key (check its spelling against the README's 'Adding a task' section)"
    if msg.startswith("Value error, "):
        msg = msg[len("Value error, ") :]
    got = err.get("input")
    if kind not in ("model_type",) and not isinstance(got, (dict, list)):
        msg += f" (got {got!r})"
    return msg


def parse_scene(data: object, source: str = "<scene>") -> Scene:
    """Validate an already-parsed mapping; raises one :class:`SceneError`."""
    if not isinstance(data, dict):
        raise SceneError(source, "", f"the top level must be a mapping of keys, got {type(data).__name__}")
    try:
        scene = Scene.model_validate(data)
    except ValidationError as exc:
        first = exc.errors()[0]
        raise SceneError(source, _key_path(first["loc"]), _friendly(first)) from None
    _check_names(scene, source)
    _check_goal(scene, source)
    _check_geometry(scene, source)
    return scene


def load_scene(path: str | Path) -> Scene:
    """Read and validate one task file; raises one :class:`SceneError` on any problem."""
    path = Path(path)
    source = str(path)
    if not path.is_file():
        raise SceneError(source, "", "no such task file")
    if path.stat().st_size > MAX_FILE_BYTES:
        raise SceneError(source, "", f"file is larger than {MAX_FILE_BYTES} bytes; a task file is small")
    text = path.read_text(encoding="utf-8", errors="replace")
    try:
        data = yaml.load(text, Loader=_GuardedLoader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or str(exc)
        raise SceneError(source, where, f"not valid YAML: {problem}") from None
    return parse_scene(data, source)


def file_sha256(path: str | Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _check_goal(scene: Scene, source: str) -> None:
    """Goal rules that refer to other parts of the file; each error names its key path."""
    goal = scene.goal
    if goal.target == "ee":
        if goal.ee_sample is None:
            raise SceneError(source, "goal.ee_sample", "goal.target 'ee' needs an ee_sample region")
        if goal.placements:
            raise SceneError(source, "goal.placements", "goal.target 'ee' takes no placements")
    elif not goal.placements:
        raise SceneError(source, "goal.placements", "must name at least one object (or set target: ee)")
    by_name = {o.name: o for o in scene.objects}
    for i, placement in enumerate(goal.placements):
        key = f"goal.placements[{i}]"
        if placement.object not in by_name:
            raise SceneError(source, f"{key}.object", f"{placement.object!r} is not one of the objects {sorted(by_name)}")
        if by_name[placement.object].fixed:
            raise SceneError(source, f"{key}.object", f"{placement.object!r} is fixed and cannot be moved to a goal")
        if placement.on is not None and (placement.on not in by_name or not by_name[placement.on].fixed):
            raise SceneError(source, f"{key}.on", f"{placement.on!r} must name a fixed object")
    if scene.robot.control == "ee_delta_xy" and goal.space == "xyz":
        raise SceneError(source, "goal.space", "planar control (robot.control: ee_delta_xy) cannot reach xyz goals")


def _check_names(scene: Scene, source: str) -> None:
    """Objects and obstacles need unique names; the error names the second body using one."""
    seen: dict[str, str] = {}
    for group in ("objects", "obstacles"):
        for i, body in enumerate(getattr(scene, group)):
            key = f"{group}[{i}].name"
            if body.name in seen:
                raise SceneError(
                    source, key, f"duplicate body name {body.name!r} (also {seen[body.name]}): "
                    "objects and obstacles need unique names"
                )
            seen[body.name] = key


def _check_geometry(scene: Scene, source: str) -> None:
    """Semantic checks a schema cannot express: regions on the table, goals clear of obstacles."""
    tx, ty = scene.table.center
    hx, hy = scene.table.size[0] / 2, scene.table.size[1] / 2

    def on_table(x, y):
        return tx - hx <= x <= tx + hx and ty - hy <= y <= ty + hy

    def region_corners(sampler: Sampler):
        (lx, ly), (ux, uy) = sampler.uniform.low, sampler.uniform.high
        return [(lx, ly), (lx, uy), (ux, ly), (ux, uy)]

    for i, obj in enumerate(scene.objects):
        if not all(on_table(x, y) for x, y in region_corners(obj.init)):
            raise SceneError(source, f"objects[{i}].init.uniform", "the sampling region leaves the table")
    for i, placement in enumerate(scene.goal.placements):
        if placement.sample is None:
            continue
        key = f"goal.placements[{i}].sample.uniform"
        if not all(on_table(x, y) for x, y in region_corners(placement.sample)):
            raise SceneError(source, key, "the goal region leaves the table")
        margin = scene.object(placement.object).footprint_radius
        for j, obstacle in enumerate(scene.obstacles):
            if all(obstacle.contains_xy(x, y, margin) for x, y in _grid(placement.sample, 5)):
                raise SceneError(
                    source, key, f"the goal region lies inside obstacle {obstacle.name!r} (obstacles[{j}])"
                )
    if scene.goal.ee_sample is not None:
        lo, hi = scene.robot.workspace.low, scene.robot.workspace.high
        for x, y in region_corners(scene.goal.ee_sample):
            if not (lo[0] <= x <= hi[0] and lo[1] <= y <= hi[1]):
                raise SceneError(source, "goal.ee_sample.uniform", "the goal region leaves robot.workspace")
    x, y = scene.robot.ee_start
    lo, hi = scene.robot.workspace.low, scene.robot.workspace.high
    if not (lo[0] <= x <= hi[0] and lo[1] <= y <= hi[1]):
        raise SceneError(source, "robot.ee_start", "the start lies outside robot.workspace")


def _grid(sampler: Sampler, n: int):
    (lx, ly), (ux, uy) = sampler.uniform.low, sampler.uniform.high
    for i in range(n):
        for j in range(n):
            yield lx + (ux - lx) * i / (n - 1), ly + (uy - ly) * j / (n - 1)
