"""``drm_init_from``: a run's DRM starts from another run's trained DRM (harness/drm_warm_start.py)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch
import yaml

import harness.train as train_module
from cli.main import main
from harness.config import ConfigError, build_config, config_to_yaml
from harness.drm_warm_start import WarmStartError, load_drm_source, warm_start
from harness.train import train
from replan.drm import DRM, images_to_tensor

torch.set_num_threads(1)


def fake_source_run(folder, method="replan", stage="epochs", drm_steps=1234, **drm_changes):
    """A run folder as a finished representation stage leaves it: config.yaml and a checkpoint with
    the DRM (its weights perturbed, so that a copy can be told from a fresh DRM)."""
    config = build_config(method, "push", "pybullet", 5, "smoke")
    config = dataclasses.replace(config, drm=dataclasses.replace(config.drm, **drm_changes))
    folder.mkdir(parents=True)
    (folder / "config.yaml").write_text(config_to_yaml(config))
    drm = DRM(config.drm)
    with torch.no_grad():
        for p in drm.parameters():
            p.add_(0.01)
        drm.step.fill_(drm_steps)
    method_state = {"drm": drm.state_dict()} if method != "rig" else {"vae": {}}
    torch.save({"state": {"stage": stage, "representation_step": 20, "epoch": 0}, "method": method_state},
               folder / "checkpoint.pt")
    return drm


def test_warm_start_copies_the_drm_and_restarts_the_background_at_these_images(tmp_path):
    source_drm = fake_source_run(tmp_path / "source")
    config = build_config("replan", "push", "sapien", 0, "smoke")
    source = load_drm_source(str(tmp_path / "source"), config.drm)
    assert source.info["task"] == "push" and source.info["sim"] == "pybullet" and source.info["seed"] == 5
    assert source.info["drm_steps"] == 1234 and len(source.info["checkpoint_sha256"]) == 64

    images = np.random.default_rng(0).integers(0, 256, size=(30, 64, 64, 3), dtype=np.uint8)
    drm = DRM(config.drm)
    warm_start(drm, source, images, np.random.default_rng(0))
    assert int(drm.step) == 1234  # the warm-ups and annealing are over
    copied = {k: v for k, v in drm.state_dict().items() if k != "bg_static"}
    for name, value in copied.items():
        assert torch.equal(value, source_drm.state_dict()[name]), name
    median = images_to_tensor(images).median(dim=0, keepdim=True).values.clamp(0.02, 0.98)
    assert torch.allclose(drm.bg_static, torch.log(median / (1 - median)))  # this scene's table, not the source's
    assert not torch.allclose(drm.bg_static, source_drm.bg_static)


@pytest.mark.parametrize("make_source, message", [
    (lambda path: None, "is not a run folder with a checkpoint"),
    (lambda path: fake_source_run(path, stage="representation"), "has not finished training its DRM"),
    (lambda path: fake_source_run(path, method="rig"), "is a rig run, which trains no DRM"),
    (lambda path: fake_source_run(path, cell_px=8), "does not fit this run's drm config"),
], ids=["missing", "unfinished", "no-drm", "other-architecture"])
def test_a_source_that_cannot_start_this_drm_is_refused(tmp_path, make_source, message):
    make_source(tmp_path / "source")
    with pytest.raises(WarmStartError, match=message):
        load_drm_source(str(tmp_path / "source"), build_config("replan", "push", "sapien", 0, "smoke").drm)


def test_only_methods_that_train_a_drm_take_the_option(tmp_path):
    with pytest.raises(ConfigError, match="rig trains none"):
        build_config("rig", "push", "pybullet", 0, "smoke", overrides={"drm_init_from": str(tmp_path)})


def test_a_bad_source_exits_2_before_anything_is_written(tmp_path, capsys):
    overrides = tmp_path / "warm.yaml"
    overrides.write_text(yaml.safe_dump({"drm_init_from": str(tmp_path / "nowhere")}))
    out = tmp_path / "run"
    assert main(["--task", "push", "--budget", "smoke", "--config", str(overrides), "--out", str(out),
                 "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert "nowhere is not a run folder with a checkpoint" in err and len(err.splitlines()) == 1
    assert not out.exists()


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore:DRM found no object")  # the fake source's DRM is untrained
def test_a_run_trains_its_drm_from_the_source_records_it_and_resumes_without_it(tmp_path, monkeypatch):
    source_drm = fake_source_run(tmp_path / "source")
    config = build_config("replan", "push", "pybullet", 0, "smoke",
                          overrides={"drm_init_from": str(tmp_path / "source")})
    real_fit, real_epoch, seen = train_module._fit_representation, train_module._train_one_epoch, {}

    def fit_seeing_the_start(method, *args):
        seen["step"] = int(method.drm.step)
        seen["weights"] = {k: v.clone() for k, v in method.drm.state_dict().items() if k != "bg_static"}
        return real_fit(method, *args)

    def killed_in_the_first_epoch(*args):
        raise KeyboardInterrupt

    monkeypatch.setattr(train_module, "_fit_representation", fit_seeing_the_start)
    monkeypatch.setattr(train_module, "_train_one_epoch", killed_in_the_first_epoch)
    with pytest.raises(KeyboardInterrupt):
        train(config, str(tmp_path / "run"), progress=False)
    assert seen["step"] == 1234
    assert all(torch.equal(v, source_drm.state_dict()[k]) for k, v in seen["weights"].items())
    saved = yaml.safe_load((tmp_path / "run" / "config.yaml").read_text())
    assert saved["drm_init_from"] == str(tmp_path / "source")

    (tmp_path / "source" / "checkpoint.pt").unlink()  # past its DRM stage a run no longer needs the source
    monkeypatch.setattr(train_module, "_train_one_epoch", real_epoch)
    train(config, str(tmp_path / "run"), resume=True, progress=False)
    drm_state = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=False)["method"]["drm"]
    assert int(drm_state["step"]) == 1234 + config.budget.representation_steps  # trained on from the source's
    provenance = json.loads((tmp_path / "run" / "provenance.json").read_text())
    assert provenance["drm_init"]["from"] == str(tmp_path / "source") and provenance["drm_init"]["sim"] == "pybullet"
    assert provenance["drm_init"]["seed"] == 5


def test_the_report_says_where_each_drm_started(tmp_path, capsys):
    rows = [{"epoch": 1, "env_steps": 200, "wall_s": 60.0, "eval/success_rate": 0.0, "eval/final_distance": 0.2}]
    for name, method, drm_init in [("warm", "replan", {"task": "push", "sim": "pybullet", "seed": 5}),
                                   ("fresh", "replan", None), ("vae", "rig", None)]:
        run = tmp_path / name
        run.mkdir()
        (run / "config.yaml").write_text(config_to_yaml(build_config(method, "push", "sapien", 0, "quick")))
        (run / "metrics.jsonl").write_text(json.dumps(rows[0]) + "\n")
        if drm_init:
            (run / "provenance.json").write_text(json.dumps({"drm_init": drm_init}))
    assert main(["report", str(tmp_path / "warm"), str(tmp_path / "fresh"), str(tmp_path / "vae")]) == 0
    table = capsys.readouterr().out.strip().splitlines()
    header = [c.strip() for c in next(line for line in table if line.startswith("| method")).split("|")]
    column = header.index("DRM from")
    assert [[c.strip() for c in row.split("|")][column] for row in table[-3:]] == ["push, pybullet, s5", "scratch", "-"]
