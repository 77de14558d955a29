"""The task-file schema: every bundled task validates; every malformed file gives ONE SceneError
whose message names the file and the key path of the problem."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
import yaml

from sims.sampling import sample_episode
from sims.scene import SceneError, load_scene
from sims.tasks import BUNDLED_TASKS_DIR, load_task, task_files
from tests.helpers import TASKS

PUSH_YAML = BUNDLED_TASKS_DIR / "push.yaml"


@pytest.fixture(scope="module")
def push_data() -> dict:
    return yaml.safe_load(PUSH_YAML.read_text())


@pytest.mark.parametrize("task", TASKS)
def test_every_task_file_validates_and_samples_episodes(task):
    path = task_files()[task]
    try:
        scene = load_task(task)
    except SceneError as err:  # pragma: no cover - the failure message is the point
        pytest.fail(f"bundled task file {path} does not validate: {err}")
    for seed in range(5):
        episode = sample_episode(scene, seed)
        assert set(episode.objects) == {o.name for o in scene.objects}, f"{task}: episode misses objects"
        assert episode.goal.shape == (len(scene.goal_targets), scene.goal_dim_per_target), (
            f"{task}: goal of shape {episode.goal.shape} for targets {scene.goal_targets}"
        )


def test_there_are_bundled_tasks_and_push_is_one_of_them():
    # the malformed-file cases below mutate push.yaml; the task list drives every other test
    assert "push" in TASKS, f"tasks/push.yaml is gone; bundled tasks: {TASKS}"


# --- malformed files ---------------------------------------------------------------------------
def _without(path):
    def mutate(d):
        *parents, last = path
        node = d
        for k in parents:
            node = node[k]
        del node[last]

    return mutate


def _set(path, value):
    def mutate(d):
        *parents, last = path
        node = d
        for k in parents:
            node = node[k]
        node[last] = value

    return mutate


def _duplicate_object(d):
    d["objects"].append(copy.deepcopy(d["objects"][0]))


def _obstacle_named_like_the_puck(d):
    d["obstacles"] = [
        {"name": "puck", "shape": "box", "half_size": [0.01, 0.01, 0.01], "rgba": [1, 1, 1, 1],
         "pose": {"p": [0.4, 0.4, 0.01]}}
    ]


def _obstacle_over_the_goal_region(d):
    # push's goal region is x in [-0.15, 0.1], y in [-0.2, 0.2]; this block covers all of it
    d["obstacles"] = [
        {"name": "block", "shape": "box", "half_size": [0.2, 0.3, 0.02], "rgba": [0.3, 0.3, 0.3, 1],
         "pose": {"p": [-0.02, 0.0, 0.02]}}
    ]


MALFORMED = [
    # id, mutation of push.yaml's data, expected key path, words the problem must contain
    ("missing-top-level-key", _without(["horizon"]), "horizon", "missing"),
    ("missing-nested-key", _without(["physics", "dt"]), "physics.dt", "missing"),
    ("missing-shape-dimension", _without(["objects", 0, "radius"]), "objects[0]", "radius"),
    ("wrong-type-string-for-number", _set(["objects", 0, "radius"], "big"), "objects[0].radius", "number"),
    ("wrong-type-string-for-integer", _set(["horizon"], "long"), "horizon", "integer"),
    ("wrong-type-mapping-for-list", _set(["objects"], {"puck": 1}), "objects", "list"),
    ("negative-radius", _set(["objects", 0, "radius"], -0.03), "objects[0].radius", "greater than 0"),
    ("negative-table-size", _set(["table", "size"], [1.0, -1.0, 0.05]), "table.size[1]", "greater than 0"),
    ("zero-mass", _set(["objects", 0, "mass"], 0.0), "objects[0].mass", "greater than 0"),
    ("unknown-shape", _set(["objects", 0, "shape"], "cone"), "objects[0].shape", "cone"),
    ("duplicate-object-names", _duplicate_object, "objects[1].name", "duplicate"),
    ("obstacle-named-like-an-object", _obstacle_named_like_the_puck, "obstacles[0].name", "duplicate"),
    ("goal-region-inside-an-obstacle", _obstacle_over_the_goal_region, "goal.placements[0].sample.uniform",
     "inside obstacle 'block'"),
    ("unknown-key", _set(["objects", 0, "colour"], [1, 0, 0, 1]), "objects[0].colour", "unknown key"),
    ("unknown-top-level-key", _set(["extras"], 1), "extras", "unknown key"),
    ("boolean-for-integer", _set(["horizon"], True), "horizon", "integer"),
    ("integer-for-boolean", _set(["objects", 0, "fixed"], 1), "objects[0].fixed", "boolean"),
    ("goal-names-no-object", _set(["goal", "placements", 0, "object"], "ball"), "goal.placements[0].object",
     "not one of the objects"),
    ("goal-without-placements", _set(["goal", "placements"], []), "goal.placements", "at least one object"),
    ("xyz-goal-with-planar-control", _set(["goal", "space"], "xyz"), "goal.space", "planar control"),
]


def _write(tmp_path: Path, name: str, data=None, text: str | None = None) -> Path:
    path = tmp_path / f"{name}.yaml"
    path.write_text(text if text is not None else yaml.safe_dump(data, sort_keys=False))
    return path


def _one_scene_error(path: Path) -> SceneError:
    with pytest.raises(SceneError) as info:
        load_scene(path)
    err = info.value
    message = str(err)
    assert "\n" not in message, f"expected one error, got a multi-line report:\n{message}"
    assert message.startswith(str(path)), f"the message does not start with the file name {path}: {message!r}"
    return err


@pytest.mark.parametrize("mutate,key_path,problem", [pytest.param(*c[1:], id=c[0]) for c in MALFORMED])
def test_malformed_file_gives_one_error_naming_file_and_key_path(tmp_path, push_data, mutate, key_path, problem):
    data = copy.deepcopy(push_data)
    mutate(data)
    path = _write(tmp_path, "bad", data)
    err = _one_scene_error(path)
    assert err.key_path == key_path, f"key path {err.key_path!r}, expected {key_path!r} (message: {err})"
    assert f"{path}: {key_path}: " in str(err), f"the message does not name {key_path!r}: {err}"
    assert problem in err.problem, f"the problem does not say {problem!r}: {err.problem!r}"


def test_goal_region_partly_over_an_obstacle_is_allowed(tmp_path, push_data):
    # only a region *entirely* inside an obstacle is an error; sampling rejects the covered part
    data = copy.deepcopy(push_data)
    data["obstacles"] = [{"name": "block", "shape": "box", "half_size": [0.03, 0.03, 0.02],
                          "rgba": [0.3, 0.3, 0.3, 1], "pose": {"p": [0.05, 0.15, 0.02]}}]
    scene = load_scene(_write(tmp_path, "partly", data))
    assert scene.obstacles[0].name == "block"


def test_a_file_that_is_not_yaml_gives_the_line_and_column(tmp_path):
    path = _write(tmp_path, "broken", text="name: push\nobjects: [1, 2\n  - {: x\n")
    err = _one_scene_error(path)
    assert err.key_path.startswith("line 3, column"), f"expected the position of the syntax error: {err}"
    assert "not valid YAML" in err.problem, err.problem


def test_an_alias_bomb_is_refused_before_it_expands(tmp_path):
    # billion laughs: 9 levels of 9 references each would expand to 9**9 strings
    lines = ['a0: &a0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    for i in range(1, 9):
        refs = ", ".join([f"*a{i - 1}"] * 9)
        lines.append(f"a{i}: &a{i} [{refs}]")
    path = _write(tmp_path, "bomb", text="\n".join(lines) + "\n")
    err = _one_scene_error(path)
    assert "alias" in err.problem, f"the alias bomb was not recognised as one: {err}"


def test_a_few_yaml_aliases_are_still_fine(tmp_path):
    # the alias guard must not refuse ordinary anchors: give the puck the table's colour by reference
    text = PUSH_YAML.read_text()
    table_rgba, puck_rgba = "rgba: [0.55, 0.45, 0.35, 1.0]", "rgba: [0.85, 0.15, 0.15, 1.0]"
    assert table_rgba in text and puck_rgba in text, "push.yaml's colours changed; update this test"
    text = text.replace(table_rgba, "rgba: &wood [0.55, 0.45, 0.35, 1.0]").replace(puck_rgba, "rgba: *wood")
    scene = load_scene(_write(tmp_path, "anchors", text=text))
    assert scene.objects[0].rgba == scene.table.rgba == (0.55, 0.45, 0.35, 1.0)


@pytest.mark.parametrize(
    "text,kind", [("- a\n- b\n", "list"), ("just a string\n", "str"), ("", "NoneType"), ("42\n", "int")],
    ids=["list", "scalar", "empty-file", "number"],
)
def test_a_top_level_that_is_not_a_mapping_is_one_error(tmp_path, text, kind):
    path = _write(tmp_path, "toplevel", text=text)
    err = _one_scene_error(path)
    assert "top level must be a mapping" in err.problem and kind in err.problem, err


def test_a_missing_file_is_one_error(tmp_path):
    err = _one_scene_error(tmp_path / "nope.yaml")
    assert "no such task file" in err.problem, err


def test_bare_on_key_is_a_string_not_a_yaml_1_1_boolean(tmp_path):
    # `{object: cube_a, on: base_a}` must mean "on base_a"; YAML 1.1 would read the key as True
    text = (BUNDLED_TASKS_DIR / "pick_place.yaml").read_text().replace('"on"', "on")
    scene = load_scene(_write(tmp_path, "bare_on", text=text))
    assert all(p.on is not None for p in scene.goal.placements), scene.goal.placements


def test_obstacle_bounds_are_the_walls_outer_faces_grown_by_the_margin():
    assert load_task("push").obstacle_bounds() is None, "push has no obstacles"
    scene = load_task("pusher_1")
    (x0, y0), (x1, y1) = scene.obstacle_bounds(0.03)
    # the U's outer faces, each grown by 3 cm: left wall x -0.175, right 0.025, open end y -0.015, closed wall 0.15
    assert (x0, y0, x1, y1) == pytest.approx((-0.205, -0.045, 0.055, 0.18))
    puck = scene.movable_objects[0]
    start = puck.init.uniform.low
    assert x0 < start[0] < x1 and y0 < start[1] < y1, "the puck starts inside the U"
    goal = scene.goal.placements[0].sample.uniform.low
    assert goal[1] > y1, "the goal region lies beyond the grown box: a puck there touches no wall"


def test_a_rotated_box_obstacle_extends_by_its_rotated_footprint(tmp_path, push_data):
    import math

    data = copy.deepcopy(push_data)
    q = [math.cos(math.pi / 8), 0.0, 0.0, math.sin(math.pi / 8)]  # 45 degrees about z
    data["obstacles"] = [{"name": "block", "shape": "box", "half_size": [0.02, 0.01, 0.02],
                          "pose": {"p": [0.1, -0.2, 0.02], "q": q}, "rgba": [0.3, 0.3, 0.3, 1.0]}]
    path = tmp_path / "rotated.yaml"
    path.write_text(yaml.safe_dump(data))
    (x0, y0), (x1, y1) = load_scene(path).obstacle_bounds()
    half = 0.03 / math.sqrt(2)  # (0.02 + 0.01) cos 45
    assert (x0, y0, x1, y1) == pytest.approx((0.1 - half, -0.2 - half, 0.1 + half, -0.2 + half))
