"""The one parallel runner: map a picklable function over tasks in a process pool, with a progress bar.

Results come back in completion order as (task index, result); a task that raises is reported as an
exception object so the caller can record it and go on. ``workers=1`` runs in-process (easy to debug,
and what tests use to stay deterministic and quick).
"""

from __future__ import annotations

import argparse
import os
import sys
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


def _single_thread_initializer() -> None:
    # Each worker gets one core; nested BLAS/torch threads would oversubscribe.
    os.environ["OMP_NUM_THREADS"] = "1"
    # Only when torch is already loaded (inherited through fork): importing it here would cost every
    # worker seconds, and a later import reads OMP_NUM_THREADS above anyway.
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(1)


def parallel_map(
    fn: Callable[[Any], Any],
    tasks: Sequence[Any],
    workers: int | None = None,
    desc: str = "",
    unit: str = "item",
    disable_progress: bool | None = None,
    max_pending: int | None = None,
) -> Iterator[tuple[int, Any]]:
    """Yield (index, fn(tasks[index]) or the exception it raised), with a tqdm bar (rate and ETA).

    At most ``max_pending`` tasks (default 4 per worker) are in flight, so memory stays bounded.
    """
    workers = default_workers() if workers is None else max(1, workers)
    bar = tqdm(total=len(tasks), desc=desc, unit=unit, disable=disable_progress, dynamic_ncols=True)
    try:
        if workers == 1 or len(tasks) <= 1:
            for index, task in enumerate(tasks):
                try:
                    result = fn(task)
                except Exception as exc:  # recorded by the caller, the run goes on
                    result = exc
                bar.update(1)
                yield index, result
            return
        max_pending = max_pending or 4 * workers
        with ProcessPoolExecutor(max_workers=workers, initializer=_single_thread_initializer) as pool:
            pending: dict[Any, int] = {}
            next_index = 0
            while next_index < len(tasks) or pending:
                while next_index < len(tasks) and len(pending) < max_pending:
                    pending[pool.submit(fn, tasks[next_index])] = next_index
                    next_index += 1
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for future in done:
                    index = pending.pop(future)
                    exc = future.exception()
                    bar.update(1)
                    yield index, (exc if exc is not None else future.result())
    finally:
        bar.close()


@dataclass(frozen=True)
class ExecutionOptions:
    """How a command spreads its tasks: ``workers`` processes (None: all cores, 1: in this process).

    The one place where the execution choice of every command lives: a console script builds it once
    with :func:`execution_from_args` and hands it to the library, whose loops call :meth:`map`. A
    further executor (e.g. a cluster) is a field here, an option in :func:`add_execution_arguments`
    and a branch in :meth:`map`.
    """

    workers: int | None = None

    @property
    def worker_count(self) -> int:
        """The number of processes :meth:`map` runs (all cores when ``workers`` is None)."""
        return default_workers() if self.workers is None else max(1, int(self.workers))

    def map(self, fn: Callable[[Any], Any], tasks: Sequence[Any], desc: str = "", unit: str = "item",
            disable_progress: bool | None = None,
            max_pending: int | None = None) -> Iterator[tuple[int, Any]]:
        """:func:`parallel_map` of ``fn`` over ``tasks`` with these options."""
        return parallel_map(fn, tasks, workers=self.workers, desc=desc, unit=unit,
                            disable_progress=disable_progress, max_pending=max_pending)


def add_execution_arguments(parser: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    """The command-line options of :class:`ExecutionOptions` (``--workers``)."""
    parser.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")


def execution_from_args(args: argparse.Namespace) -> ExecutionOptions:
    """:class:`ExecutionOptions` from options added by :func:`add_execution_arguments`."""
    return ExecutionOptions(workers=args.workers)
