"""The one parallel runner: map a picklable function over tasks, with a progress bar on the driver.

Results come back in completion order as (task index, result); a task that raises is reported as an
exception object so the caller can record it and go on. :func:`parallel_map` runs the tasks in a
local process pool (``workers=1``: in-process, easy to debug, and what tests use to stay
deterministic and quick); :func:`chore_eval.common.ray_executor.ray_map` runs them on a Ray cluster
with the same contract. :class:`ExecutionOptions` is the seam between the two: a console script builds
it once from ``--workers``, ``--executor`` and ``--ray-address`` and the library's loops call its
:meth:`~ExecutionOptions.map`.

A run-wide record that every task needs (a method's options, a scoring configuration) goes in
``shared``: it is sent to each worker once (the pool's initializer; Ray's object store), not with every
task, and tasks then get it as a second argument, ``fn(task, shared)``. Workers never see the driver's
memory otherwise (a Ray worker may be on another machine), so whatever a task needs must be in the task
or in ``shared``.

Workers die with their parent: each pool worker asks the kernel for SIGKILL when its parent process
exits (Linux ``prctl(PR_SET_PDEATHSIG)``), or elsewhere watches the parent's pid from a thread, so a
``kill -9`` of the command leaves no idle workers behind. Ray's workers are not ours: the raylet of
their node owns them (see :mod:`chore_eval.common.ray_executor`).
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass
from typing import Any

from tqdm import tqdm


def default_workers() -> int:
    """All cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def thread_budget() -> int:
    """Threads one computation of this process may use: ``OMP_NUM_THREADS`` when set (1 in the pool's
    workers), else all cores."""
    try:
        return max(1, int(os.environ["OMP_NUM_THREADS"]))
    except (KeyError, ValueError):
        return default_workers()


def single_thread() -> None:
    """Make this worker process use one core (nested BLAS/torch threads would oversubscribe)."""
    os.environ["OMP_NUM_THREADS"] = "1"
    # Only when torch is already loaded (inherited through fork): importing it here would cost every
    # worker seconds, and a later import reads OMP_NUM_THREADS above anyway.
    torch = sys.modules.get("torch")
    if torch is not None and torch.get_num_threads() != 1:
        torch.set_num_threads(1)


@contextlib.contextmanager
def torch_threads(count: int | None) -> Iterator[None]:
    """torch's intra-op threads set to ``count`` inside the block (None: unchanged), restored after."""
    import torch

    before = torch.get_num_threads()
    if count is not None and count != before:
        torch.set_num_threads(count)
    try:
        yield
    finally:
        if torch.get_num_threads() != before:
            torch.set_num_threads(before)


_WORKER_SHARED: Any = None
#: ``prctl`` option that sends the calling process a signal when its parent exits (linux/prctl.h).
PR_SET_PDEATHSIG = 1
#: How often the fallback watchdog looks at the parent's pid, in seconds.
WATCHDOG_PERIOD_S = 0.5


def _parent_death_signal() -> bool:
    """Ask the kernel to SIGKILL this process when its parent exits; False where prctl is not there."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def _watch_parent(parent: int) -> None:
    """Exit this process as soon as its parent is no longer ``parent`` (it died; we were re-parented)."""
    while os.getppid() == parent:
        time.sleep(WATCHDOG_PERIOD_S)
    os._exit(1)


def die_with_parent(parent: int) -> None:
    """Make this worker process end when its parent ``parent`` (a pid) dies: the parent-death signal,
    else a daemon thread on the parent's pid; the process ends now when the parent is already gone."""
    if not _parent_death_signal():
        threading.Thread(target=_watch_parent, args=(parent,), name="parent-watchdog", daemon=True).start()
    if os.getppid() != parent:  # the parent died before the signal was asked for
        os._exit(1)


def _pool_initializer(shared: Any, parent: int) -> None:
    global _WORKER_SHARED
    die_with_parent(parent)
    single_thread()
    _WORKER_SHARED = shared


def _with_shared(fn: Callable[[Any, Any], Any], task: Any) -> Any:
    return fn(task, _WORKER_SHARED)


def parallel_map(
    fn: Callable[[Any], Any],
    tasks: Sequence[Any],
    workers: int | None = None,
    desc: str = "",
    unit: str = "item",
    disable_progress: bool | None = None,
    max_pending: int | None = None,
    shared: Any = None,
) -> Iterator[tuple[int, Any]]:
    """Yield (index, fn(tasks[index]) or the exception it raised), with a tqdm bar (rate and ETA).

    ``fn(task, shared)`` instead when ``shared`` is given (handed to each worker process once). At most
    ``max_pending`` tasks (default 4 per worker) are in flight, so memory stays bounded.
    """
    workers = default_workers() if workers is None else max(1, workers)
    bar = tqdm(total=len(tasks), desc=desc, unit=unit, disable=disable_progress, dynamic_ncols=True)
    try:
        if workers == 1 or len(tasks) <= 1:
            for index, task in enumerate(tasks):
                try:
                    result = fn(task) if shared is None else fn(task, shared)
                except Exception as exc:  # recorded by the caller, the run goes on
                    result = exc
                bar.update(1)
                yield index, result
            return
        max_pending = max_pending or 4 * workers
        with ProcessPoolExecutor(max_workers=workers, initializer=_pool_initializer,
                                 initargs=(shared, os.getpid())) as pool:
            pending: dict[Any, int] = {}
            next_index = 0
            while next_index < len(tasks) or pending:
                while next_index < len(tasks) and len(pending) < max_pending:
                    task = tasks[next_index]
                    future = pool.submit(fn, task) if shared is None else pool.submit(_with_shared, fn, task)
                    pending[future] = next_index
                    next_index += 1
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for future in done:
                    index = pending.pop(future)
                    exc = future.exception()
                    bar.update(1)
                    yield index, (exc if exc is not None else future.result())
    finally:
        bar.close()


EXECUTORS = ("local", "ray")


@dataclass(frozen=True)
class ExecutionOptions:
    """How a command spreads its tasks.

    ``executor`` "local": ``workers`` processes on this machine (None: all cores, 1: in this process).
    "ray": tasks on the Ray cluster at ``ray_address`` (see :func:`~chore_eval.common.ray_executor.connect`;
    "auto" starts a local Ray when none is running), at most ``workers`` at once (None: every CPU of
    the cluster); a task whose worker dies is run again up to ``max_retries`` times.

    The one place where the execution choice of every command lives: a console script builds it once
    with :func:`execution_from_args` and hands it to the library, whose loops call :meth:`map`.
    """

    workers: int | None = None
    executor: str = "local"
    ray_address: str = "auto"
    max_retries: int = 3

    def __post_init__(self) -> None:
        if self.executor not in EXECUTORS:
            raise ValueError(f"unknown executor {self.executor!r}; expected one of {', '.join(EXECUTORS)}")
        if self.workers is not None and self.workers < 1:
            raise ValueError(f"--workers must be at least 1, got {self.workers}")
        if self.max_retries < 0:
            raise ValueError(f"max_retries must be 0 or more, got {self.max_retries}")

    @property
    def worker_count(self) -> int:
        """Processes of the local pool (all cores when ``workers`` is None): what work that stays on
        this machine (a dataset scan) uses."""
        return default_workers() if self.workers is None else max(1, int(self.workers))

    def map(self, fn: Callable[..., Any], tasks: Sequence[Any], desc: str = "", unit: str = "item",
            disable_progress: bool | None = None, max_pending: int | None = None,
            shared: Any = None) -> Iterator[tuple[int, Any]]:
        """(index, ``fn(task)`` or ``fn(task, shared)``, or the exception raised) of every task, in
        completion order: :func:`parallel_map`, or for Ray
        :func:`~chore_eval.common.ray_executor.ray_map`."""
        if self.executor == "ray":
            from chore_eval.common.ray_executor import ray_map

            return ray_map(fn, tasks, shared=shared, workers=self.workers, address=self.ray_address,
                           max_retries=self.max_retries, desc=desc, unit=unit,
                           disable_progress=disable_progress, max_pending=max_pending)
        return parallel_map(fn, tasks, workers=self.workers, desc=desc, unit=unit,
                            disable_progress=disable_progress, max_pending=max_pending, shared=shared)

    def record(self) -> dict[str, Any]:
        """The JSON-ready record of these options for provenance files (no outputs depend on them)."""
        record: dict[str, Any] = {"executor": self.executor, "workers": self.workers}
        if self.executor == "ray":
            record.update(ray_address=self.ray_address, max_retries=self.max_retries)
        return record


def add_execution_arguments(parser: argparse.ArgumentParser | argparse._ArgumentGroup,
                            task: str = "task", note: str = "") -> None:
    """``--workers``, ``--executor`` and ``--ray-address`` (:class:`ExecutionOptions`); ``task`` names
    what one task is in the help ("frame", "item", "view"), ``note`` is added to ``--workers``' help."""
    parser.add_argument("--workers", type=int, default=None, metavar="N",
                        help=f"processes, one {task} per task (default: all cores); with --executor ray, "
                             "the most tasks run at once (default: every CPU of the cluster)"
                             + (f"; {note}" if note else ""))
    parser.add_argument("--executor", choices=EXECUTORS, default="local",
                        help=f"where the {task}s run: local (a process pool on this machine, the default) "
                             "or ray (the workers of a Ray cluster, reading and writing the same paths "
                             "through shared storage; needs pip install 'chore-toolkit[ray]'). Outputs are "
                             "the same bytes either way")
    parser.add_argument("--ray-address", default=None, metavar="ADDR",
                        help="with --executor ray: the cluster to join, HOST:PORT of its head node (or "
                             "ray://HOST:10001); 'auto' (default) joins the cluster of RAY_ADDRESS or the "
                             "one 'ray start' runs on this machine, else starts a local Ray for this run; "
                             "'local' always starts one")


def execution_from_args(args: argparse.Namespace) -> ExecutionOptions:
    """:class:`ExecutionOptions` from the options of :func:`add_execution_arguments`. ValueError (a
    one-line message) for bad values, ``--ray-address`` without ``--executor ray``, or ``--executor
    ray`` without Ray installed."""
    executor = getattr(args, "executor", "local")
    address = getattr(args, "ray_address", None)
    if executor != "ray" and address is not None:
        raise ValueError("--ray-address only applies to --executor ray")
    if executor == "ray":
        from chore_eval.common.ray_executor import import_ray

        import_ray()
    return ExecutionOptions(workers=args.workers, executor=executor, ray_address=address or "auto")
