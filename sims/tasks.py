"""Where task files live and how a task name or path becomes a validated :class:`Scene`.

Every ``*.yaml`` under ``tasks/`` is a task named after its file; ``REPLAN_BENCH_TASKS`` (a
``:``-separated list of folders) adds more. A path to a YAML file works wherever a name does.
"""

from __future__ import annotations

import os
from pathlib import Path

from sims.scene import Scene, SceneError, load_scene

BUNDLED_TASKS_DIR = Path(__file__).resolve().parent.parent / "tasks"


class UnknownTaskError(ValueError):
    """A task name that no task file provides."""


def task_dirs() -> list[Path]:
    extra = [Path(p) for p in os.environ.get("REPLAN_BENCH_TASKS", "").split(os.pathsep) if p]
    return [BUNDLED_TASKS_DIR, *extra]


def task_files() -> dict[str, Path]:
    """All task files by name, bundled first (a later folder cannot shadow a bundled task)."""
    found: dict[str, Path] = {}
    for folder in task_dirs():
        for path in sorted(folder.glob("*.yaml")):
            found.setdefault(path.stem, path)
    return found


def task_names() -> list[str]:
    return sorted(task_files())


def resolve_task(task: str | os.PathLike) -> Path:
    """A task name or a path to a YAML file -> the file's path."""
    text = os.fspath(task)
    if text.endswith((".yaml", ".yml")) or os.sep in text:
        path = Path(text)
        if not path.is_file():
            raise UnknownTaskError(f"task file {text!r} does not exist")
        return path
    files = task_files()
    if text not in files:
        raise UnknownTaskError(
            f"unknown task {text!r}; known tasks: {', '.join(sorted(files))} "
            "(or pass a path to a task YAML; `replan-bench tasks` lists them)"
        )
    return files[text]


def load_task(task: str | os.PathLike) -> Scene:
    """Load and validate a task by name or path (raises SceneError or UnknownTaskError)."""
    return load_scene(resolve_task(task))


__all__ = ["Scene", "SceneError", "UnknownTaskError", "load_task", "resolve_task", "task_files", "task_names"]
