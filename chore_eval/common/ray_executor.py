"""The Ray executor behind ``--executor ray``: a command's tasks on a Ray cluster, or on a local Ray.

The contract is :func:`chore_eval.common.parallel.parallel_map`'s: (task index, result or the exception
the task raised) in completion order, the progress bar on the driver. What differs:

- Tasks run in Ray worker processes, possibly on other machines. They get only what their arguments
  carry (the task, and the run's ``shared`` record sent once to the object store), never the driver's
  memory; they read inputs from and write outputs to the paths those name, so every node must see
  the same paths (a shared file system) and have the same toolkit installed (checked once, at
  connection). A task runs in the driver's working directory when its node has that folder, so a
  relative path means there what it means on the driver.
- A task whose worker dies (killed, out of memory, node lost) is run again by Ray, up to
  ``max_retries`` times; when it keeps dying it comes back as :class:`WorkerLostError`. An exception
  raised by the task itself is not retried (it would fail again) and comes back as it is.
- At most ``max_pending`` tasks are submitted at a time and each returns a small record (arrays go to
  files), so the object store holds the shared record and a few results.

Ray is an optional dependency (``pip install 'chore-toolkit[ray]'``); this module imports it only when
called.
"""

from __future__ import annotations

import functools
import os
import sys
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

from tqdm import tqdm

#: ``--ray-address`` values that are no cluster address.
AUTO, LOCAL = "auto", "local"
#: Object store of a Ray started for one run: tasks return small records, so a small store suffices
#: (Ray's default takes 30 % of the machine's memory).
LOCAL_OBJECT_STORE_BYTES = 256 * 2**20
#: Ray starts its workers at niceness 15 (the raylet's ``worker_niceness``), below every other process:
#: a Ray started for one run gives them the priority of the local pool's workers instead.
LOCAL_SYSTEM_CONFIG = {"worker_niceness": 0}
INSTALL_HINT = "pip install 'chore-toolkit[ray]'"


class RayUnavailableError(ValueError):
    """``--executor ray`` without Ray installed, or a Ray cluster that cannot be reached or used."""


class WorkerLostError(RuntimeError):
    """A task whose worker died on every attempt (the first and each retry)."""


def import_ray():
    """The ``ray`` module, or :class:`RayUnavailableError` saying what to install."""
    try:
        import ray
    except ImportError:
        raise RayUnavailableError(f"--executor ray needs Ray, an optional dependency: {INSTALL_HINT}"
                                  ) from None
    return ray


@dataclass(frozen=True)
class Cluster:
    """The Ray this process is connected to: its address, CPUs and whether this run started it."""

    address: str
    cpus: int
    started_here: bool


_STARTED_HERE = False
_CHECKED: set[str] = set()  # clusters whose workers were checked by this process


def connect(address: str | None = AUTO, num_cpus: int | None = None) -> Cluster:
    """Connect this process to Ray, once: an existing connection (a library user's, a test's) is used
    as it is.

    ``address``: ``auto`` (or None) joins the cluster named by ``RAY_ADDRESS`` or the one ``ray start``
    runs on this machine, and starts a local Ray for this run when there is none; ``local`` always
    starts one; anything else (``HOST:PORT``, ``ray://HOST:10001``) must be a reachable cluster. A local
    Ray gets ``num_cpus`` CPUs (default: all cores) and a small object store.
    """
    global _STARTED_HERE
    ray = import_ray()
    address = address or AUTO
    if not ray.is_initialized():
        _STARTED_HERE = False
        if address == LOCAL:
            _start_local(ray, num_cpus)
        else:
            try:
                ray.init(address=address, configure_logging=False)
            except ConnectionError as exc:
                if address != AUTO:
                    raise RayUnavailableError(f"--ray-address {address}: no Ray cluster there ({exc})"
                                              ) from None
                _start_local(ray, num_cpus)
                print(f"no Ray cluster found (RAY_ADDRESS unset, none started with 'ray start' here): "
                      f"started a local Ray with {_cpus(ray)} CPUs for this run", file=sys.stderr)
    gcs = str(ray.get_runtime_context().gcs_address)
    if gcs not in _CHECKED:
        _check_workers(ray)
        _CHECKED.add(gcs)
    return Cluster(address=gcs, cpus=_cpus(ray), started_here=_STARTED_HERE)


def _start_local(ray, num_cpus: int | None) -> None:
    from chore_eval.common.parallel import default_workers

    global _STARTED_HERE
    try:
        ray.init(num_cpus=num_cpus or default_workers(), include_dashboard=False,
                 object_store_memory=LOCAL_OBJECT_STORE_BYTES, configure_logging=False,
                 _system_config=LOCAL_SYSTEM_CONFIG)
    except Exception as exc:  # Ray raises plain Exceptions, e.g. a raylet slower than its 30 s limit
        ray.shutdown()
        raise RayUnavailableError(f"could not start a local Ray ({_first_line(exc)})") from None
    _STARTED_HERE = True


def _cpus(ray) -> int:
    return max(1, int(ray.cluster_resources().get("CPU", 1)))


def _worker_versions() -> dict[str, str]:
    """What a worker runs (compared with the driver's: same toolkit, same Python)."""
    import platform

    from chore_eval import __version__

    return {"toolkit": __version__, "python": platform.python_version()}


def _check_workers(ray) -> None:
    """One task, so that a node without the toolkit (or with another version) is one clear error
    instead of a failure per task."""
    remote = ray.remote(num_cpus=0, max_retries=1)(_worker_versions)
    try:
        theirs = ray.get(remote.remote())
    except ray.exceptions.RayError as exc:
        detail = str(exc).strip().splitlines()[-1] if str(exc).strip() else type(exc).__name__
        raise RayUnavailableError(f"the Ray workers cannot run the toolkit ({detail}); install the same "
                                  f"chore-toolkit on every node ({INSTALL_HINT})") from None
    ours = _worker_versions()
    if theirs != ours:
        raise RayUnavailableError(f"the Ray workers run chore-toolkit {theirs['toolkit']} on Python "
                                  f"{theirs['python']}, this driver {ours['toolkit']} on {ours['python']}: "
                                  "install the same versions on every node")


# ---- in the worker --------------------------------------------------------------------------------

_SHARED: dict[str, Any] = {}


def _shared_value(ref) -> Any:
    """The run's shared record, fetched once per worker process and kept (only the newest run's)."""
    import ray

    key = ref.hex()
    if key not in _SHARED:
        _SHARED.clear()
        _SHARED[key] = ray.get(ref)
    return _SHARED[key]


def _run_task(fn: Callable[..., Any], task: Any, shared: list | None, cwd: str) -> tuple[bool, Any]:
    """Run one task in a worker, in the driver's working directory ``cwd`` when this node has it:
    (True, result) or (False, the exception it raised). ``shared`` is None or [ObjectRef] (in a list,
    so that Ray hands over the reference, not a copy per task)."""
    from chore_eval.common.parallel import single_thread

    single_thread()
    if os.getcwd() != cwd and os.path.isdir(cwd):
        os.chdir(cwd)
    try:
        if shared is None:
            return True, fn(task)
        return True, fn(task, _shared_value(shared[0]))
    except Exception as exc:  # recorded by the caller, the run goes on
        return False, exc


@functools.cache
def _remote(max_retries: int):
    ray = import_ray()
    return ray.remote(num_cpus=1, max_retries=max_retries, retry_exceptions=False)(_run_task)


# ---- on the driver --------------------------------------------------------------------------------

def _outcome(ray, ref, attempts: int) -> Any:
    """A finished task's result, the exception it raised, or :class:`WorkerLostError`."""
    try:
        ok, value = ray.get(ref)
    except ray.exceptions.RayTaskError as exc:  # e.g. a result that could not be pickled
        cause = getattr(exc, "cause", None)
        return cause if isinstance(cause, Exception) else RuntimeError(_first_line(exc))
    except ray.exceptions.RayError as exc:  # the worker (or its node) died on every attempt
        return WorkerLostError(f"its Ray worker died on all {attempts} attempts ({type(exc).__name__}: "
                               f"{_first_line(exc)})")
    return value


def _first_line(exc: BaseException) -> str:
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    return lines[0] if lines else type(exc).__name__


def ray_map(
    fn: Callable[..., Any],
    tasks: Sequence[Any],
    *,
    shared: Any = None,
    workers: int | None = None,
    address: str | None = AUTO,
    max_retries: int = 3,
    desc: str = "",
    unit: str = "item",
    disable_progress: bool | None = None,
    max_pending: int | None = None,
) -> Iterator[tuple[int, Any]]:
    """Yield (index, ``fn(tasks[index])`` or the exception it raised) from Ray workers, with a tqdm bar.

    ``fn(task, shared)`` instead when ``shared`` is given (sent to the object store once). ``workers``:
    at most this many tasks at once (default: every CPU of the cluster, with as many queued behind
    them). Connects first (:func:`connect`, ``address``; a local Ray gets ``workers`` CPUs).
    """
    ray = import_ray()
    cluster = connect(address, workers)
    if max_pending is None:
        max_pending = workers if workers is not None else 2 * cluster.cpus
    remote = _remote(max(0, int(max_retries)))
    bar = tqdm(total=len(tasks), desc=desc, unit=unit, disable=disable_progress, dynamic_ncols=True)
    box = None if shared is None else [ray.put(shared)]
    cwd = os.getcwd()
    pending: dict[Any, int] = {}
    try:
        next_index = 0
        while next_index < len(tasks) or pending:
            while next_index < len(tasks) and len(pending) < max(1, max_pending):
                pending[remote.remote(fn, tasks[next_index], box, cwd)] = next_index
                next_index += 1
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                index = pending.pop(ref)
                outcome = _outcome(ray, ref, max_retries + 1)
                bar.update(1)
                yield index, outcome
    finally:
        bar.close()
        for ref in pending:  # the caller stopped early (an error, Ctrl-C): nothing left running
            try:
                ray.cancel(ref)
            except Exception:  # already finished or its worker gone
                pass
        del box
