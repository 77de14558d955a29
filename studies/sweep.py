"""A grid of runs (``replan-bench sweep``): methods x tasks x simulators x seeds, on this machine's
cores or on a Ray cluster, then the same tables as ``replan-bench compare``.

    OUT/
      sweep.md, sweep.csv            one row per (task, sim, method), mean and std over seeds
      <task>-<sim>/                  exactly a ``compare`` folder:
        comparison.md/.csv, learning_curves.png
        <method>-s<seed>/            a run folder (harness/run_folder.py) + train.log

Choices:

- Every run is ``replan-bench train`` in a fresh Python process (``execute``), its stdout and stderr
  appended to ``train.log`` in its run folder. A crash, a leak or a wedged simulator stays inside
  one run, and a failed run can be shown with its own log. Both executors call ``execute``, so
  they write the same folders and tables.
- ``LocalExecutor``: a thread pool whose threads each wait on one such process. ``RayExecutor``:
  each run is a Ray task asking for ``cpus_per_run`` CPUs and ``gpus_per_run`` GPUs; on a cluster
  the output folder must be on a filesystem every node sees (the driver reads the results there).
- At most ``capacity`` runs are submitted at a time (the workers, or the cluster's CPUs / GPUs per
  run), so "running" in the progress bar is exact and a retry joins the back of the queue.
- A run whose ``eval.json`` exists is finished and not submitted; a folder holding a
  ``config.yaml`` but no ``eval.json`` resumes from its checkpoint (as in ``compare``). A failed run
  is retried once (resuming when it got as far as writing its config); after that it is reported
  and the grid goes on. A (task, sim) table lists the methods whose every seed finished.
- Stopping the sweep (Ctrl-C, or SIGTERM to its process) stops the runs it started
  (``stop_runs``: SIGTERM, which a run survives as a checkpoint at most one epoch old), so no run
  trains on unseen; the same command resumes them. With Ray the sweep cancels its tasks
  (``ray.cancel``), which raises ``KeyboardInterrupt`` in the task, and ``execute`` then stops its
  run the same way, on whichever node it runs.
"""

from __future__ import annotations

import concurrent.futures
import datetime
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import yaml
from tqdm.auto import tqdm

from harness.run_folder import CONFIG, EVAL
from rlcore.atomic import write_text
from studies import compare
from studies.tables import markdown_table

SWEEP_MD, SWEEP_CSV, RUN_LOG = "sweep.md", "sweep.csv", "train.log"
ATTEMPTS = 2  # the first try and one retry
LOG_TAIL_LINES = 20
STOPPED_LINE = "=== stopped (SIGTERM); the same sweep command resumes it\n"  # in train.log
_RUNNING: set[subprocess.Popen] = set()  # this process's run processes, for stop_runs
_RUNNING_LOCK = threading.Lock()
_STOPPING = threading.Event()  # set by stop_runs: a run process started after it is stopped at once


@dataclass(frozen=True)
class Run:
    method: str
    task: str  # a task name or a YAML path, as given
    sim: str
    seed: int

    @property
    def group(self) -> str:
        """The (task, sim) sub-folder: a ``compare`` folder."""
        return f"{Path(self.task).stem}-{self.sim}"

    @property
    def name(self) -> str:
        return f"{self.group}/{self.method}-s{self.seed}"


@dataclass(frozen=True)
class Options:
    """What every run of the grid shares."""

    out: str  # absolute
    budget: str
    num_envs: int = 1
    overrides: dict | None = None  # the --config file's contents, sent to every run
    cwd: str | None = None  # where a relative task path resolves (the driver's working directory)


@dataclass(frozen=True)
class Attempt:
    run: Run
    attempt: int  # 1, or 2 for the retry
    returncode: int  # 0: the run finished (eval.json written)
    log: str
    tail: str = ""  # the log's last lines, when it failed
    wall_s: float = 0.0

    @property
    def ok(self) -> bool:
        return self.returncode == 0


def grid(methods, tasks, sims, seeds) -> list[Run]:
    return [Run(m, t, s, seed) for t in tasks for s in sims for m in methods for seed in seeds]


def run_folder(out, run: Run) -> Path:
    return compare.run_folder(Path(out) / run.group, run.method, run.seed)


def is_finished(out, run: Run) -> bool:
    return (run_folder(out, run) / EVAL).is_file()


def _tail(path: Path, lines: int = LOG_TAIL_LINES) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return ""


def execute(run: Run, options: Options, attempt: int = 1) -> Attempt:
    """Train (or resume) one run in a fresh ``replan-bench train`` process; never raises for a failed run."""
    _let_ray_cancel_reach_this_task()
    folder = run_folder(options.out, run)
    folder.mkdir(parents=True, exist_ok=True)
    log = folder / RUN_LOG
    resume = (folder / CONFIG).is_file()
    command = [sys.executable, "-m", "cli.main", "train", "--method", run.method, "--task", run.task,
               "--sim", run.sim, "--seed", str(run.seed), "--budget", options.budget,
               "--num-envs", str(options.num_envs), "--out", str(folder), "--no-progress"]
    if resume:
        command.append("--resume")
    started = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="replan-sweep-") as scratch:
        if options.overrides:  # written here, on the node that runs it: no shared path needed for it
            config = Path(scratch) / "overrides.yaml"
            config.write_text(yaml.safe_dump(options.overrides))
            command += ["--config", str(config)]
        with open(log, "a") as stream:
            stamp = datetime.datetime.now().isoformat(timespec="seconds")
            stream.write(f"=== sweep attempt {attempt} ({'resume' if resume else 'new run'}), {stamp}: "
                         f"{' '.join(command)}\n")
            stream.flush()
            try:
                process = subprocess.Popen(command, stdout=stream, stderr=subprocess.STDOUT, cwd=options.cwd,
                                           env={**os.environ, "PYTHONUNBUFFERED": "1"})
            except OSError as exc:  # the interpreter could not start at all
                stream.write(f"could not start the run: {exc}\n")
                returncode = -1
            else:
                with _RUNNING_LOCK:
                    _RUNNING.add(process)
                    if _STOPPING.is_set():
                        process.terminate()
                try:
                    returncode = _wait_interruptibly(process)
                except KeyboardInterrupt:  # a Ray task cancelled by its sweep: stop the run with it
                    process.terminate()
                    process.wait()
                    stream.write(STOPPED_LINE)
                    raise
                finally:
                    with _RUNNING_LOCK:
                        _RUNNING.discard(process)
                if returncode == -signal.SIGTERM:
                    stream.write(STOPPED_LINE)
    if returncode == 0 and not (folder / EVAL).is_file():
        returncode = -1  # exited cleanly without an evaluation: not finished
    wall = time.monotonic() - started
    return Attempt(run, attempt, returncode, str(log), "" if returncode == 0 else _tail(log), wall)


def _let_ray_cancel_reach_this_task() -> None:
    """Ray cancels a running task by raising ``KeyboardInterrupt`` in it as a SIGINT would, which
    Python skips while SIGINT is ignored, as it is in a sweep started in the background
    (``replan-bench sweep ... &`` from a script, ``nohup``) and in every process it starts: there the
    cancelled run would go on training. Give SIGINT back its handler (in the task's main thread only;
    the local executor's threads are stopped through ``stop_runs``)."""
    if threading.current_thread() is threading.main_thread() and signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)


def _wait_interruptibly(process: subprocess.Popen) -> int:
    """``process.wait()`` in one-second slices: Ray's cancellation raises ``KeyboardInterrupt`` in
    the task between two Python instructions, which a single blocking wait would never reach."""
    while True:
        try:
            return process.wait(timeout=1.0)
        except subprocess.TimeoutExpired:
            pass


def stop_runs() -> int:
    """SIGTERM the run processes this process started that are still running and wait for them to
    exit; returns how many there were."""
    with _RUNNING_LOCK:
        _STOPPING.set()
        running = [p for p in _RUNNING if p.poll() is None]
    for process in running:
        process.terminate()
    for process in running:
        process.wait()
    return len(running)


# -- executors -----------------------------------------------------------------------------------
class LocalExecutor:
    """Up to ``workers`` runs at once on this machine."""

    def __init__(self, workers: int):
        self.capacity = workers
        self._pool = concurrent.futures.ThreadPoolExecutor(max_workers=workers, thread_name_prefix="sweep")

    def submit(self, run: Run, options: Options, attempt: int):
        return self._pool.submit(execute, run, options, attempt)

    def wait(self, handles, timeout: float) -> list:
        done, _ = concurrent.futures.wait(handles, timeout=timeout, return_when=concurrent.futures.FIRST_COMPLETED)
        return list(done)

    def result(self, handle) -> Attempt:
        return handle.result()

    def stop(self) -> int:
        """Stop the runs in flight (``stop_runs``); returns how many there were."""
        return stop_runs()

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


class RayExecutor:
    """Each run a Ray task. Uses the Ray session already started in this process if there is one;
    otherwise connects to ``address`` ("auto", "host:port", "ray://host:port") or, without one,
    starts Ray on this machine (and stops it on close)."""

    def __init__(self, address: str | None = None, cpus_per_run: float = 1, gpus_per_run: float = 0,
                 workers: int | None = None):
        import ray

        self._ray = ray
        self._started_here = not ray.is_initialized()
        if self._started_here:
            ray.init(address=address, log_to_driver=False)
        self._remote = ray.remote(num_cpus=cpus_per_run, num_gpus=gpus_per_run)(execute)
        if workers is None:
            resources = ray.cluster_resources()
            fits = [int(resources.get("CPU", 0) // cpus_per_run)] if cpus_per_run > 0 else []
            if gpus_per_run > 0:
                fits.append(int(resources.get("GPU", 0) // gpus_per_run))
            workers = min(fits) if fits else 1
        self.capacity = max(1, workers)
        self._in_flight: set = set()

    def submit(self, run: Run, options: Options, attempt: int):
        handle = self._remote.remote(run, options, attempt)
        self._in_flight.add(handle)
        return handle

    def wait(self, handles, timeout: float) -> list:
        done, _ = self._ray.wait(list(handles), num_returns=1, timeout=timeout)
        return done

    def result(self, handle) -> Attempt:
        self._in_flight.discard(handle)
        return self._ray.get(handle)

    def stop(self, timeout: float = 120.0) -> int:
        """Cancel the tasks in flight (each stops its run, see ``execute``) and wait up to ``timeout``
        seconds for them to end; returns how many were running."""
        handles = list(self._in_flight)
        finished, _ = self._ray.wait(handles, num_returns=len(handles), timeout=0) if handles else ([], [])
        for handle in handles:
            self._ray.cancel(handle)
        if handles:
            self._ray.wait(handles, num_returns=len(handles), timeout=timeout)
        self._in_flight.clear()
        return len(handles) - len(finished)

    def close(self) -> None:
        if self._started_here:
            self._ray.shutdown()


# -- the grid ------------------------------------------------------------------------------------
def run_grid(runs: list[Run], options: Options, executor, progress: bool = True, log=print) -> list[Attempt]:
    """Every unfinished run of the grid through ``executor``, each retried once on failure.

    Returns the runs that still failed after their retry (their last attempt)."""
    _STOPPING.clear()
    todo = deque()
    for run in runs:
        if is_finished(options.out, run):
            log(f"[sweep] {run.name}: finished, not rerun")
        else:
            todo.append((run, 1))
    failed: list[Attempt] = []
    pending: dict = {}  # handle -> (run, attempt)
    bar = tqdm(total=len(runs), initial=len(runs) - len(todo), desc="sweep", unit="run", file=sys.stderr,
               disable=not progress, dynamic_ncols=True)

    def show() -> None:
        bar.set_postfix(done=bar.n - len(failed), running=len(pending), failed=len(failed), refresh=True)

    try:
        while todo or pending:
            while todo and len(pending) < executor.capacity:
                run, attempt = todo.popleft()
                pending[executor.submit(run, options, attempt)] = (run, attempt)
            show()
            for handle in executor.wait(list(pending), timeout=5.0):
                run, attempt = pending.pop(handle)
                try:
                    outcome = executor.result(handle)
                except Exception as exc:  # the worker itself died (a Ray node lost, say): the run failed
                    outcome = Attempt(run, attempt, -1, str(run_folder(options.out, run) / RUN_LOG),
                                      f"{type(exc).__name__}: {exc}".strip()[-2000:])
                if outcome.ok:
                    log(f"[sweep] {run.name}: finished in {outcome.wall_s / 60:.1f} min"
                        + (" (on its retry)" if attempt > 1 else ""))
                    bar.update(1)
                elif attempt < ATTEMPTS:
                    log(f"[sweep] {run.name}: failed (exit {outcome.returncode}), retrying once; log {outcome.log}")
                    todo.append((run, attempt + 1))
                else:
                    failed.append(outcome)
                    log(f"[sweep] {run.name}: FAILED twice (exit {outcome.returncode}); log {outcome.log}, last lines:\n"
                        + "\n".join(f"    {line}" for line in outcome.tail.splitlines()))
                    bar.update(1)
        show()
    finally:
        bar.close()
    return failed


# -- the tables ----------------------------------------------------------------------------------
def summary(out, methods, tasks, sims, seeds) -> tuple[list[dict], list[str]]:
    """``compare.summary`` rows with their task and sim, for every (task, sim, method) whose every
    seed finished; and the names of the (task, sim, method) left out."""
    rows, missing = [], []
    for task in tasks:
        for sim in sims:
            group = Run("", task, sim, 0).group
            complete = [m for m in methods if all(is_finished(out, Run(m, task, sim, s)) for s in seeds)]
            missing += [f"{group}/{m}" for m in methods if m not in complete]
            if complete:
                rows += [{"task": Path(task).stem, "sim": sim, **row}
                         for row in compare.summary(Path(out) / group, complete, seeds)]
    return rows, missing


def markdown(rows: list[dict]) -> str:
    return markdown_table(["task", "sim", "method", "seeds", *compare.RESULT_HEADER],
                          [[r["task"], r["sim"], r["method"], r["seeds"], *compare.result_cells(r)] for r in rows])


def write_tables(out, methods, tasks, sims, seeds, budget: str) -> tuple[str, list[str]]:
    """Each (task, sim) folder's comparison (as ``compare`` writes it) and OUT/sweep.md, sweep.csv.

    Returns the sweep table and the (task, sim, method) left out because a seed did not finish."""
    rows, missing = summary(out, methods, tasks, sims, seeds)
    for task in tasks:
        for sim in sims:
            group = Run("", task, sim, 0).group
            complete = [r["method"] for r in rows if (r["task"], r["sim"]) == (Path(task).stem, sim)]
            if complete:
                compare.write_comparison(Path(out) / group, complete, seeds,
                                         f"{Path(task).stem} ({sim}, {budget} budget)")
    table = markdown(rows)
    write_text(Path(out) / SWEEP_MD, table + "\n")
    if rows:
        write_text(Path(out) / SWEEP_CSV, compare.csv_text(rows))
    else:  # nothing finished: no CSV rather than a stale one
        (Path(out) / SWEEP_CSV).unlink(missing_ok=True)
    return table, missing
