"""The local pool's workers end when their parent is killed (kill -9), by the parent-death signal and by
the watchdog that stands in for it where prctl is missing."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

PARENT = textwrap.dedent("""
    import os, sys, time
    from pathlib import Path
    from chore_eval.common import parallel

    if sys.argv[2] == "watchdog":
        parallel._parent_death_signal = lambda: False  # as on a system without prctl

    def task(index, folder):
        (Path(folder) / f"{os.getpid()}.pid").write_text("")
        time.sleep(120)
        return index

    if __name__ == "__main__":
        for _ in parallel.parallel_map(task, list(range(2)), workers=2, shared=sys.argv[1],
                                       disable_progress=True):
            pass
""")


def _alive(pid: int) -> bool:
    """Whether ``pid`` is a live process (a zombie waiting for its reaper counts as gone)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except FileNotFoundError:
        return False
    except OSError:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        return True
    return "\nState:\tZ" not in status


def _wait(condition, seconds: float) -> bool:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.1)
    return condition()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize("guard", ["signal", "watchdog"])
def test_pool_workers_exit_when_the_parent_is_killed(tmp_path, guard):
    script = tmp_path / "parent.py"
    script.write_text(PARENT)
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    parent = subprocess.Popen([sys.executable, str(script), str(tmp_path), guard], env=env)
    try:
        assert _wait(lambda: len(list(tmp_path.glob("*.pid"))) == 2, 60), "the workers did not start"
        workers = [int(p.stem) for p in tmp_path.glob("*.pid")]
        assert all(_alive(pid) for pid in workers)
        parent.send_signal(signal.SIGKILL)
        parent.wait()
        assert _wait(lambda: not any(_alive(pid) for pid in workers), 15), \
            f"workers {[pid for pid in workers if _alive(pid)]} outlived their parent"
    finally:
        if parent.poll() is None:
            parent.kill()
        for path in tmp_path.glob("*.pid"):
            try:
                os.kill(int(path.stem), signal.SIGKILL)
            except ProcessLookupError:
                pass
