"""A run folder: everything one training run writes, written so that a kill never corrupts it.

    <out>/
      config.yaml        the resolved RunConfig (compared on --resume)
      provenance.json    package and simulator versions, dt, seed, git commit, task file hash
      metrics.jsonl      one JSON object per epoch (also in tb/ for TensorBoard)
      checkpoint.pt      the latest resumable state (written after every epoch), all but the replay buffer
      replay/            the replay buffer's episodes, one file per checkpoint of the episodes added
                         since the one before (``<first>-<stop>.npz``, numbered as added); files
                         whose episodes the buffer has since overwritten are deleted
      representation.json  the representation's measures when it was frozen (DRM: cells on, masks'
                         shares, object prototypes, restarts made), before any RL epoch
      eval.json          the final evaluation on the fixed goal set
      figures/           learning curve, DRM decomposition, REM heatmap, subgoals
      eval.mp4           the first evaluation episode (camera | goal image)
      train.lock         held (flock) by the process training the folder: a second one is refused

Every file is written to a temporary name and renamed into place (atomic on POSIX), so an
interrupted run leaves the previous version of each file, never half of one. ``metrics.jsonl``
is rewritten, not appended, when a resumed run drops the epochs after its checkpoint. A
checkpoint writes its replay file first and ``checkpoint.pt`` second, which counts the episodes
saved; a resumed run reads the replay files up to that count and deletes any written after it.
Saving only what is new keeps a checkpoint's cost flat as the buffer fills, where saving the
whole buffer every epoch costs more with every epoch until the ring is full.
"""

from __future__ import annotations

import json
import os
import platform
import re
import subprocess
from contextlib import contextmanager
from importlib import metadata
from pathlib import Path

import numpy as np

from harness.machine import machine_description
from rlcore.atomic import atomic_path, write_text
from rlcore.her import HERReplayBuffer
from sims.scene import file_sha256
from sims.vector import resolve_sim_backend

CONFIG, PROVENANCE, METRICS, CHECKPOINT, EVAL = "config.yaml", "provenance.json", "metrics.jsonl", "checkpoint.pt", "eval.json"
REPLAY = "replay"
REPLAY_FILE = re.compile(r"(\d+)-(\d+)\.npz")  # first and stop episode numbers
REPRESENTATION = "representation.json"
LOCK = "train.lock"


def default_run_folder(config) -> Path:
    """Where ``replan-bench train`` puts a run without ``--out``: runs/<method>-<task>-<sim>-<budget>-s<seed>
    (``transfer`` looks for finished runs there)."""
    return Path(f"runs/{config.method}-{Path(config.task).stem}-{config.sim}-{config.budget.name}-s{config.seed}")


def _git_commit() -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).parent, capture_output=True,
                             text=True, timeout=10)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=Path(__file__).parent,
                               capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    if out.returncode != 0:
        return None
    return out.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")


def provenance(task_file: Path, scene, seed: int, sim: str, sim_backend: str = "auto") -> dict:
    versions = {}
    for package in ("replan-bench", "torch", "numpy", "gymnasium", "pybullet", "sapien", "mani-skill"):
        try:
            versions[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            versions[package] = None
    return {
        "versions": versions,
        "python": platform.python_version(),
        "machine": f"{platform.machine()} ({os.cpu_count()} cores)",
        "cpu": machine_description(),  # results repeat bit for bit only on the same kind of machine
        "sim": sim,
        "sim_backend": resolve_sim_backend(sim_backend) if sim == "sapien" else None,
        "dt": scene.physics.dt,
        "substeps": scene.physics.substeps,
        "control_dt": scene.physics.control_dt,
        "seed": seed,
        "git_commit": _git_commit(),
        "task_file": str(task_file),
        "task_file_sha256": file_sha256(task_file),
    }


class RunError(ValueError):
    """A user-facing problem with a run (exit 2): resuming a different experiment, a missing checkpoint."""


class FolderBusy(RuntimeError):
    """Another process holds the run folder's writer lock."""


class RunFolder:
    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.figures = self.path / "figures"
        self._writer = None

    def exists(self) -> bool:
        return (self.path / CONFIG).is_file()

    @contextmanager
    def writer_lock(self):
        """Hold ``train.lock`` (an advisory ``flock``) while training writes this folder: a second
        ``train`` of the same folder (a resume started while the first still runs) is refused
        instead of interleaving its writes. The kernel drops the lock when its process dies, so a
        killed run never leaves a stale lock behind."""
        import fcntl

        self.path.mkdir(parents=True, exist_ok=True)
        with open(self.path / LOCK, "w") as handle:
            try:
                fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                raise FolderBusy(f"another process is training {self.path} right now; wait for it to finish "
                                 "or stop it, then resume with --resume") from None
            yield  # closing the file releases the lock

    def has_checkpoint(self) -> bool:
        return (self.path / CHECKPOINT).is_file()

    # -- metrics --------------------------------------------------------------------------------
    def metrics(self) -> list[dict]:
        path = self.path / METRICS
        if not path.is_file():
            return []
        return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]

    def log_metrics(self, row: dict) -> None:
        rows = [r for r in self.metrics() if r.get("epoch") != row.get("epoch")] + [row]
        write_text(self.path / METRICS, "".join(json.dumps(r) + "\n" for r in rows))
        writer = self._tensorboard()
        for key, value in row.items():
            if isinstance(value, int | float) and key != "epoch":
                writer.add_scalar(key, value, global_step=row.get("env_steps", row.get("epoch", 0)))
        writer.flush()

    def truncate_metrics(self, last_epoch: int) -> None:
        """Drop rows written after the checkpoint a resumed run restarts from."""
        rows = [r for r in self.metrics() if r.get("epoch", -1) <= last_epoch]
        write_text(self.path / METRICS, "".join(json.dumps(r) + "\n" for r in rows))

    def _tensorboard(self):
        if self._writer is None:
            from torch.utils.tensorboard import SummaryWriter

            self._writer = SummaryWriter(str(self.path / "tb"))
        return self._writer

    # -- checkpoints ----------------------------------------------------------------------------
    def save_checkpoint(self, state: dict) -> None:
        import torch

        with atomic_path(self.path / CHECKPOINT) as tmp:
            torch.save(state, tmp)

    def load_checkpoint(self) -> dict:
        import torch

        return torch.load(self.path / CHECKPOINT, map_location="cpu", weights_only=False)

    # -- the replay buffer ------------------------------------------------------------------------
    def _replay_files(self) -> list[tuple[int, int, Path]]:
        """(first, stop, path) of every replay file, oldest first (not the temporary files a killed
        writer may leave, whose names start with a dot)."""
        files = []
        for path in (self.path / REPLAY).glob("*.npz"):
            if match := REPLAY_FILE.fullmatch(path.name):
                files.append((int(match[1]), int(match[2]), path))
        return sorted(files)

    def save_replay(self, buffer: HERReplayBuffer, saved: int) -> int:
        """Write the episodes ``buffer`` added since episode ``saved`` (those already on disk) as
        one file; return the count to put in the checkpoint that follows."""
        stop, first = buffer.episodes_added, max(saved, buffer.oldest_episode)
        if stop > first:
            with atomic_path(self.path / REPLAY / f"{first:09d}-{stop:09d}.npz") as tmp, open(tmp, "wb") as handle:
                np.savez(handle, **buffer.episodes(first, stop))
        return stop

    def prune_replay(self, buffer: HERReplayBuffer) -> None:
        """Delete the replay files whose episodes are all overwritten in ``buffer``'s ring."""
        for _, stop, path in self._replay_files():
            if stop <= buffer.oldest_episode:
                path.unlink()

    def restore_replay(self, buffer: HERReplayBuffer, checkpoint: dict) -> None:
        """Refill an empty ``buffer`` as ``checkpoint`` (``load_checkpoint()``) left it: from the replay
        files, or from the whole buffer a checkpoint from before them holds."""
        if "buffer" in checkpoint:
            buffer.load_state_dict(checkpoint["buffer"])
        else:
            self.load_replay(buffer, checkpoint["state"]["replay_episodes"])

    def load_replay(self, buffer: HERReplayBuffer, saved: int) -> None:
        """Refill an empty ``buffer`` with the run's episodes up to ``saved`` (the checkpoint's count),
        the last ``capacity`` of them. Reads only: files written after that checkpoint are skipped
        (``discard_unsaved_replay`` deletes them), so a folder being trained can be read."""
        oldest = max(0, saved - buffer.config.capacity_episodes)
        expected = oldest
        for first, stop, path in self._replay_files():
            if first >= saved or stop <= oldest:  # not counted yet, or overwritten in the ring since
                continue
            if first > expected or stop > saved:
                raise RunError(f"{self.path / REPLAY} lacks episodes {expected}-{first} or has more than "
                               f"the checkpoint's {saved}: the run folder was changed by hand; start the run again")
            with np.load(path) as episodes:
                skip = max(0, oldest - first)  # episodes the ring has overwritten since
                buffer.add_episodes({key: episodes[key][skip:] for key in episodes.files},
                                    first=first + skip if expected == oldest else None)
            expected = stop
        if expected != saved:
            raise RunError(f"{self.path / REPLAY} holds episodes up to {expected}, the checkpoint counts {saved}: "
                           "the run folder was changed by hand; start the run again")

    def discard_unsaved_replay(self, saved: int) -> None:
        """Delete the replay files a killed run wrote after its last checkpoint (episodes from
        ``saved`` on) and any temporary file it left; for the process resuming the run, which holds
        the folder's lock."""
        for first, _, path in self._replay_files():
            if first >= saved:
                path.unlink()
        for leftover in (self.path / REPLAY).glob(".*.npz"):
            leftover.unlink()

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None
