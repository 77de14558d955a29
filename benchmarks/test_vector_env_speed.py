"""Rendered env steps per second (rgb 64x64, ``push``) collected from N = 1, 2, 4 environments at
once, for each backend, in one run, next to one raw environment as the reference.

    .venv/bin/python -m pytest benchmarks/test_vector_env_speed.py -n 0 --benchmark-enable \
        --benchmark-columns=mean,ops

- ``raw``: ``sims.make(...).step`` in this process, no vector wrapper;
- ``N=1, 2, 4``: ``harness.train.make_envs``, the environments a training run collects from
  (``SyncVectorEnv`` in-process for N = 1, ``AsyncVectorEnv`` worker processes for N > 1), built
  from the run config ``build_config("replan", "push", sim, 0, "smoke", num_envs=N)``.

On a CUDA GPU, ``test_gpu_batch_steps_per_second`` also measures ManiSkill's GPU simulation with
N = 64 and 256 environments of ``pusher_1`` at 64x64 rgb in one process (``sims.make_vector(...,
sim_backend="physx_cuda")``): steps/s, its ratio to one CPU SAPIEN environment of the same task in
the same run, and the GPU memory in use after building and stepping the batch (``extra_info``).
Without a GPU it is skipped.

One benchmark call is one vector step, N env steps; the episodes are the smoke budget's (40 steps)
and are reset as a training run resets them, so resets are part of the cost. ``extra_info`` has
``steps_per_s`` (N / mean time of a vector step) and its ratio to N = 1 and to the raw env; more
cores than environments are needed for N > 1 to pay off. Nothing here is asserted: speed is
measured, not tested.
"""

from __future__ import annotations

import numpy as np
import pytest

import sims
from harness.config import build_config
from harness.train import make_envs, task_scene

SIMS = ["pybullet", "sapien"]
NUM_ENVS = [1, 2, 4]
TASK = "push"
CASES = [(sim, n) for sim in SIMS for n in ["raw", *NUM_ENVS]]  # raw and N = 1 first: the references
STEPS_PER_S: dict[tuple[str, object], float] = {}  # (sim, case) -> measured env steps/s


class _Collector:
    """One step (N env steps) of a single env or of a vector env; resets ended episodes."""

    def __init__(self, sim: str, case):
        self.n = 1 if case == "raw" else case
        config = build_config("replan", TASK, sim, 0, "smoke", num_envs=self.n)
        scene = task_scene(config)
        if case == "raw":
            self.env = sims.make(scene, sim=sim, obs_mode="rgb", image_size=config.budget.image_size)
            self.action_shape = self.env.action_space.shape
        else:
            self.env = make_envs(config, scene)
            self.action_shape = self.env.action_space.shape  # (N, A)
        self.actions = np.random.default_rng(0).uniform(-1, 1, size=(1000, *self.action_shape)).astype(np.float32)
        self.t = 0
        self.env.reset(seed=0 if case == "raw" else list(range(self.n)))
        for _ in range(3):  # SAPIEN compiles its shaders on the first frames, in every worker
            self.step()

    def step(self) -> None:
        _, _, terminated, truncated, _ = self.env.step(self.actions[self.t % len(self.actions)])
        self.t += 1
        if np.any(terminated) or np.any(truncated):
            self.env.reset()

    def close(self) -> None:
        self.env.close()


@pytest.fixture(scope="module", params=CASES, ids=lambda p: f"{p[0]}-{'raw' if p[1] == 'raw' else f'N{p[1]}'}")
def collector(request):
    sim, case = request.param
    collector = _Collector(sim, case)
    collector.sim, collector.case = sim, case
    yield collector
    collector.close()


def test_rendered_env_steps_per_second(benchmark, collector):
    sim, case, n = collector.sim, collector.case, collector.n
    benchmark.extra_info.update({"sim": sim, "num_envs": n,
                                 "what": "sims.make(...).step" if case == "raw" else f"make_envs, N={n} vector step"})
    benchmark(collector.step)
    if benchmark.stats is None:  # --benchmark-disable (the test suite's default): ran once, nothing measured
        return
    steps_per_s = n / benchmark.stats.stats.mean
    STEPS_PER_S[(sim, case)] = steps_per_s
    benchmark.extra_info["steps_per_s"] = round(steps_per_s, 1)
    for name, reference in (("ratio_to_N1", (sim, 1)), ("ratio_to_raw", (sim, "raw"))):
        if reference in STEPS_PER_S:
            benchmark.extra_info[name] = round(steps_per_s / STEPS_PER_S[reference], 3)


GPU_NUM_ENVS = [64, 256]
GPU_TASK = "pusher_1"
GPU_IMAGE = 64


def _gpu_memory_in_use_gib() -> float:
    """Device memory in use by every allocator (PhysX and SAPIEN's renderer allocate outside torch)."""
    import torch

    free, total = torch.cuda.mem_get_info()
    return (total - free) / 2**30


@pytest.mark.skipif(not __import__("torch").cuda.is_available(), reason="ManiSkill's physx_cuda backend needs a CUDA GPU")
@pytest.mark.parametrize("n", ["cpu-raw", *GPU_NUM_ENVS], ids=lambda n: f"{GPU_TASK}-{n if n == 'cpu-raw' else f'gpu-N{n}'}")
def test_gpu_batch_steps_per_second(benchmark, n):
    idle_gib = _gpu_memory_in_use_gib()
    if n == "cpu-raw":
        env = sims.make(GPU_TASK, sim="sapien", image_size=GPU_IMAGE, sim_backend="physx_cpu")
        count, shape = 1, env.action_space.shape
        env.reset(seed=0)
    else:
        env = sims.make_vector(GPU_TASK, sim="sapien", num_envs=n, image_size=GPU_IMAGE, sim_backend="physx_cuda")
        count, shape = n, env.action_space.shape
        env.reset(seed=list(range(n)))
    actions = np.random.default_rng(0).uniform(-1, 1, size=(64, *shape)).astype(np.float32)
    step = {"t": 0}

    def one_step():
        _, _, terminated, truncated, _ = env.step(actions[step["t"] % len(actions)])
        step["t"] += 1
        if np.any(terminated) or np.any(truncated):
            env.reset()

    try:
        for _ in range(3):
            one_step()
        benchmark.extra_info.update({"task": GPU_TASK, "num_envs": count, "image": GPU_IMAGE,
                                     "gpu_memory_gib": round(_gpu_memory_in_use_gib() - idle_gib, 2),
                                     "device": __import__("torch").cuda.get_device_name()})
        benchmark(one_step)
        if benchmark.stats is None:
            return
        steps_per_s = count / benchmark.stats.stats.mean
        STEPS_PER_S[("gpu", n)] = steps_per_s
        benchmark.extra_info["steps_per_s"] = round(steps_per_s, 1)
        if ("gpu", "cpu-raw") in STEPS_PER_S:
            benchmark.extra_info["ratio_to_cpu_raw"] = round(steps_per_s / STEPS_PER_S[("gpu", "cpu-raw")], 2)
    finally:
        env.close()
