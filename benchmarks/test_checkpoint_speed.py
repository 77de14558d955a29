"""What an epoch's checkpoint costs for its replay buffer: the new episodes' file against the whole buffer.

    .venv/bin/python -m pytest benchmarks/test_checkpoint_speed.py -n 0 --benchmark-enable \
        --benchmark-columns=mean,ops

The setting is the costliest the budgets reach: ``td3-her`` from the true state on ``pusher_1``
(17-dimensional observations and goals, 2-D actions, 200-step episodes) with a full ring of 2,000
episodes, an epoch adding 2 of them. Two ways to save it, each followed by what the run does next:
- ``whole_buffer``: every stored episode inside ``checkpoint.pt`` (``RunFolder.save_checkpoint``),
  the reference;
- ``new_episodes``: the epoch's 2 episodes as one file under ``replay/`` (``RunFolder.save_replay``),
  then the files of overwritten episodes deleted (``prune_replay``), as ``harness/train.py`` does.
whole_buffer / new_episodes is the saving per epoch. ``extra_info`` has the bytes each writes.
"""

from __future__ import annotations

import numpy as np
import pytest

from harness.run_folder import RunFolder
from rlcore.her import EPISODE_FIELDS, HERConfig, HERReplayBuffer

OBS_DIM, ACTION_DIM, HORIZON, CAPACITY, EPISODES_PER_EPOCH = 17, 2, 200, 2_000, 2


def add_episodes(buffer: HERReplayBuffer, n: int, rng: np.random.Generator) -> None:
    for _ in range(n):
        buffer.add_episode(rng.random((HORIZON + 1, OBS_DIM)), rng.random((HORIZON + 1, OBS_DIM)),
                           rng.random((HORIZON, OBS_DIM)), rng.random((HORIZON, ACTION_DIM)), rng.random(HORIZON))


@pytest.fixture
def full_buffer():
    rng = np.random.default_rng(0)
    buffer = HERReplayBuffer(HORIZON, OBS_DIM, OBS_DIM, ACTION_DIM, HERConfig(capacity_episodes=CAPACITY))
    add_episodes(buffer, CAPACITY, rng)
    return buffer, rng


@pytest.mark.parametrize("what", ["whole_buffer", "new_episodes"])
def test_replay_checkpoint_cost(benchmark, tmp_path, full_buffer, what):
    buffer, rng = full_buffer
    folder = RunFolder(tmp_path)
    saved = [folder.save_replay(buffer, 0) if what == "new_episodes" else 0]  # the run so far, on disk

    def epoch_checkpoint():
        add_episodes(buffer, EPISODES_PER_EPOCH, rng)  # the epoch's episodes, new since the last checkpoint
        if what == "whole_buffer":
            whole = {key: getattr(buffer, key)[:buffer.size] for key in EPISODE_FIELDS}
            folder.save_checkpoint({"buffer": {**whole, "next_index": buffer.next_index, "size": buffer.size}})
            return tmp_path / "checkpoint.pt"
        saved[0] = folder.save_replay(buffer, saved[0])
        folder.prune_replay(buffer)
        return max((tmp_path / "replay").glob("*.npz"))

    written = benchmark(epoch_checkpoint)
    benchmark.extra_info["bytes_written"] = written.stat().st_size
    benchmark.extra_info["folder_bytes"] = sum(p.stat().st_size for p in tmp_path.rglob("*") if p.is_file())
