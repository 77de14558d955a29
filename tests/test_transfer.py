"""``replan-bench transfer``: the same state rendered by both simulators, the alignment map, the
robustness matrix end to end under the ``smoke`` budget in both directions, and bad input."""

from __future__ import annotations

import csv
import json
import math
import os

import numpy as np
import pytest

import harness.train as train_module
from cli.main import main
from rlcore.probes import collect_labelled
from studies import transfer
from tests.helpers import label_centroid, silhouette, top_face_point

CENTROID_TOL_PX = 1.5
DIRECTIONS = [pytest.param("pybullet", "sapien", id="pybullet-physics-sapien-images"),
              pytest.param("sapien", "pybullet", id="sapien-physics-pybullet-images")]


# -- the same state in both simulators ------------------------------------------------------------
@pytest.mark.parametrize("sim,other", DIRECTIONS)
def test_a_hybrid_pair_is_the_other_simulators_image_of_the_same_state(make_env, sim, other):
    hybrid = make_env("push", sim, "rgb", render_sim=other)
    alone = make_env("push", other, "rgb")
    alone.reset(seed=0)
    puck = hybrid.scene.objects[0]
    for state in transfer.paired_states(hybrid, 3, seed=5):
        state.qpos[0] = 2.8  # the arm swung round, out of view: nothing hides the puck
        hybrid.set_state(state)
        own_rgb, own_seg, other_rgb, other_seg = transfer.render_pair(hybrid)
        p, q = state.objects[puck.name][:3], state.objects[puck.name][3:7]
        for name, seg, camera in ((sim, own_seg, hybrid.physics.camera), (other, other_seg, hybrid.renderer.camera)):
            centroid, count = label_centroid(seg, hybrid.segmentation_labels[puck.name])
            assert count > 0, f"{name}: the puck at {p} is not in the image"
            for what, expected in (("outline", silhouette(camera, puck, p, q)[0]),
                                   ("top face", camera.project(top_face_point(puck, p)))):
                err = np.linalg.norm(centroid - expected)
                assert err <= CENTROID_TOL_PX, f"{name}: puck centroid {centroid} is {err:.2f} px from the {what} {expected}"
        # the other image is the other simulator's own picture of this state, and not this one's
        alone.set_state(state)
        assert np.abs(other_rgb.astype(int) - alone.render_rgb()).max() <= 1
        assert np.abs(other_rgb.astype(int) - own_rgb).mean() > 2, "both renderers drew the same image: blind check"


@pytest.mark.parametrize("sim,other", DIRECTIONS)
def test_labelled_pairs_are_the_diagnose_frames_rendered_by_both(make_env, sim, other):
    hybrid = make_env("push", sim, "rgb", render_sim=other)
    own, rendered = transfer.collect_labelled_pairs(hybrid, episodes=1, seed=3, every=25)
    reference = collect_labelled(make_env("push", sim, "rgb"), episodes=1, seed=3, every=25)
    for key in reference:  # the physics simulator's half is exactly what studies.diagnose measures
        assert np.array_equal(own[key], reference[key]), key
    assert np.array_equal(rendered["object_xy"], own["object_xy"])
    assert not np.array_equal(rendered["images"], own["images"])
    overlap = (rendered["objects"] & own["objects"]).sum() / (rendered["objects"] | own["objects"]).sum()
    assert overlap > 0.6, f"the puck's masks in the two renderings barely overlap (IoU {overlap:.2f})"


# -- the alignment map ----------------------------------------------------------------------------
def test_the_linear_map_recovers_a_known_map():
    rng = np.random.default_rng(0)
    source = rng.normal(size=(50, 6))
    weight, bias = rng.normal(size=(6, 4)), rng.normal(size=4)
    fitted = transfer.fit_linear_map(source, source @ weight + bias + 1e-4 * rng.normal(size=(50, 4)))
    assert np.allclose(fitted.weight, weight, atol=1e-2) and np.allclose(fitted.bias, bias, atol=1e-2)
    constant = transfer.fit_linear_map(np.ones((10, 3)), rng.normal(size=(10, 2)))  # nothing to fit: the mean
    assert np.isfinite(constant.weight).all() and np.allclose(constant(np.ones((1, 3))), constant.bias)


def test_the_alignment_maps_each_part_on_its_own_and_wraps_encode():
    rng = np.random.default_rng(1)
    parts = {"robot": slice(0, 3), "object 0": slice(3, 5)}
    robot_map, object_map = rng.normal(size=(3, 3)), np.array([[0.0, -1.0], [1.0, 0.0]])  # a rotation
    source = rng.normal(size=(40, 5)).astype(np.float32)
    target = np.concatenate([source[:, :3] @ robot_map + 0.5, source[:, 3:] @ object_map - 0.2], axis=1)
    alignment = transfer.fit_alignment(source, target, parts)
    assert alignment.pairs == 40 and list(alignment.maps) == ["robot", "object 0"]
    assert np.allclose(alignment.maps["object 0"][1].weight, object_map, atol=1e-3)
    assert np.allclose(alignment(source), target, atol=1e-3)

    class Fake:
        name, marker = "fake", 42

        def encode(self, images):
            return source[: len(images)]

    aligned = transfer.AlignedMethod(Fake(), alignment)
    images = np.zeros((7, 8, 8, 3), dtype=np.uint8)
    assert np.allclose(aligned.encode(images), target[:7], atol=1e-3)
    assert aligned.marker == 42 and aligned.name == "fake"  # everything but encode is the method's own


# -- end to end -----------------------------------------------------------------------------------
SMOKE = ["--budget", "smoke", "--no-progress"]


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """The study of both directions for REPlan and RIG under smoke, training its runs where
    ``replan-bench train`` puts them (in a scratch working directory)."""
    root = tmp_path_factory.mktemp("transfer")
    readme = root / "README.md"
    readme.write_text("intro\n<!-- transfer:begin -->\nold\n<!-- transfer:end -->\nrest\n")
    cwd = os.getcwd()
    os.chdir(root)
    try:
        code = main(["transfer", "--task", "push", "--train-sim", "pybullet", "--eval-sim", "sapien",
                     "--both-directions", "--methods", "replan", "rig", "--pairs", "20", "--out", "study",
                     "--update-readme", str(readme), *SMOKE])
    finally:
        os.chdir(cwd)
    return root, code


@pytest.mark.slow
def test_the_study_runs_end_to_end_in_both_directions(study):
    root, code = study
    assert code == 0
    out = root / "study"
    for name in ("transfer.json", "transfer.md", "transfer.csv", "transfer_matrix.png"):
        assert (out / name).is_file(), name
    for method in ("replan", "rig"):
        for sim, other in (("pybullet", "sapien"), ("sapien", "pybullet")):
            assert (out / f"pairs-{method}-push-{sim}-to-{other}.png").is_file()
            assert (root / "runs" / f"{method}-push-{sim}-smoke-s0" / "eval.json").is_file()  # trained where train puts it
    data = json.loads((out / "transfer.json").read_text())
    assert data["columns"] == ["pybullet (in-sim)", "pybullet -> sapien", "sapien (in-sim)", "sapien -> pybullet"]
    measured = {(m["method"], m["train_sim"]): m for m in data["measurements"]}
    assert set(measured) == {(m, s) for m in ("replan", "rig") for s in ("pybullet", "sapien")}
    keys = [key for key, *_ in transfer.ROWS]
    not_for_rig = {"robot_iou", "object_iou", "relative_latent_shift_robot", "relative_latent_shift_objects",
                   "rem_accuracy_rerendered", "physics/rem_accuracy", "both/rem_accuracy"}
    for (method, sim), m in measured.items():
        assert m["eval_sim"] != sim and m["pairs"] == 20 and m["goals"] == 2
        for side in ("reference", "transfer"):
            for key in keys:
                value = m[side][key]
                applies = side == "transfer" or "latent_shift" not in key  # no shift in-sim
                applies = applies and not (method == "rig" and key in not_for_rig)
                if applies:
                    assert value is not None and math.isfinite(value), f"{method} {sim} {side} {key}: {value}"
                else:
                    assert value is None, f"{method} {sim} {side} {key} should be n/a, is {value}"
        for key in ("images/success_rate", "physics/success_rate", "both/success_rate", "aligned/success_rate"):
            assert 0.0 <= m["transfer"][key] <= 1.0
        # the in-sim column is the run's own diagnostics, on the same frames
        diagnosed = json.loads((root / m["run"] / "diagnose.json").read_text())
        assert m["reference"]["reconstruction_mse"] == pytest.approx(diagnosed["reconstruction_mse"], rel=1e-6)
        if method == "replan":
            assert m["reference"]["robot_iou"] == pytest.approx(diagnosed["robot_iou"])
            assert m["alignment_parts"] == ["robot", "object 0"]
        else:
            assert m["alignment_parts"] == ["latent"]

    rows = list(csv.reader((out / "transfer.csv").read_text().splitlines()))
    assert rows[0][:5] == ["task", "method", "shift", "metric", "key"] and rows[0][5:] == data["columns"]
    assert len(rows) == 1 + 2 * len(transfer.ROWS)
    rig_iou = next(r for r in rows if r[1] == "rig" and r[4] == "robot_iou")
    assert rig_iou[5:] == ["n/a"] * 4
    table = (out / "transfer.md").read_text()
    assert "| push | replan | images | DRM robot mask IoU |" in table and "K = 20 paired states" in table
    text = (root / "README.md").read_text()
    assert "\nold\n" not in text and "| push | rig | both + alignment |" in text and text.endswith("rest\n")


@pytest.mark.slow
def test_finished_runs_are_reused_not_retrained(study, monkeypatch, capsys):
    root, code = study
    assert code == 0
    monkeypatch.chdir(root)
    monkeypatch.setattr(train_module, "train", lambda *a, **k: pytest.fail("a finished run was retrained"))
    assert main(["transfer", "--task", "push", "--train-sim", "sapien", "--methods", "rig", "--pairs", "5",
                 "--episodes", "2", "--out", "one", *SMOKE]) == 0
    data = json.loads((root / "one" / "transfer.json").read_text())
    assert data["columns"] == ["sapien (in-sim)", "sapien -> pybullet"]
    assert "finished run" in capsys.readouterr().err
    assert main(["transfer", "--runs", "runs/rig-push-pybullet-smoke-s0", "--pairs", "5", "--episodes", "2",
                 "--out", "given", "--no-progress"]) == 0
    data = json.loads((root / "given" / "transfer.json").read_text())
    assert data["columns"] == ["pybullet (in-sim)", "pybullet -> sapien"]


# -- bad input ------------------------------------------------------------------------------------
@pytest.mark.parametrize("args,message", [
    (["--task", "nope"], "nope"),
    (["--task", "push", "--train-sim", "gazebo"], "unknown simulator 'gazebo'"),
    (["--task", "push", "--train-sim", "sapien", "--eval-sim", "sapien"], "both sapien"),
    (["--task", "push", "--methods", "nope"], "unknown method 'nope'"),
    (["--task", "push", "--pairs", "1"], "--pairs must be at least 2"),
    ([], "say what to measure"),
    (["--runs", "missing"], "is not a run folder with a checkpoint"),
    (["--runs", "config-only"], "is not a run folder with a checkpoint"),
    (["--runs", "config-only", "--task", "push"], "leave out --task"),
    (["--task", "push", "--update-readme", "NOTES.md"], "NOTES.md does not exist"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, monkeypatch, capsys, args, message):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "config-only").mkdir()
    (tmp_path / "config-only" / "config.yaml").write_text("method: replan\n")
    assert main(["transfer", *args, "--budget", "smoke"]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err
    assert not (tmp_path / "runs").exists(), "nothing is trained before the input is checked"


def test_the_alignment_maps_the_robot_parts_together_and_each_object_alone():
    from harness.config import RunConfig
    from harness.train import make_method
    from rlcore.method import EnvSpec
    from studies.transfer import latent_parts

    spec = EnvSpec(image_size=64, action_dim=2, horizon=100, n_objects=2)
    replan = make_method(RunConfig(method="replan"), spec)  # z^{ro,m} (8), its keypoint (2), two objects
    assert latent_parts(replan) == {"robot": slice(0, 10), "object 0": slice(10, 12), "object 1": slice(12, 14)}
    rig = make_method(RunConfig(method="rig"), spec)  # a VAE's latent has no parts
    assert latent_parts(rig) == {"latent": slice(0, rig.latent_dim)}
