"""The built-in worlds' rows (Q1–Q8) in a worker process, beside the model's stages.

The Q rows read only the built-in worlds (tiger, aliased rooms, the small grid), never the
model under study, and they are small-model numpy and Python (one core, holding the GIL),
while the model's stages are the numba kernels on the worker threads. So a default run
starts them first in one worker process (``--jobs 2``, the default on two or more cores)
and collects them where the serial run computes them; on the paper grid this takes
their ~6 s off the run's critical path. With ``--jobs 1``, or where no process can be
started, they run in the main process, as before: the rows are the same either way (the
same functions on the same seeded inputs).
"""

from __future__ import annotations

import os
import pickle
import signal
import subprocess
import sys

from survival_em.verify.timing import StageTime

__all__ = ["WORKER_TAG", "default_jobs", "WorldsRows"]

#: Appended to the stage names of the rows computed in the worker (their times overlap the
#: main process's stages).
WORKER_TAG = " [worker process]"


def default_jobs() -> int:
    """2 when this process may use two or more cores, else 1."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - platforms without sched_getaffinity
        cores = os.cpu_count() or 1
    return 2 if cores >= 2 else 1


def _worlds(policy_class: str) -> tuple[list, list[StageTime]]:
    """The Q rows and the stages that produced them."""
    from survival_em.verify.pomdp_checks import pomdp_checks
    from survival_em.verify.timing import Timings

    timings = Timings()
    rows = pomdp_checks(policy_class, timings=timings)
    return rows, timings.stages


def _worker_env() -> dict:
    """This environment with the folder holding this ``survival_em`` first on PYTHONPATH, so
    the worker imports the same package even when this process found it by a path of its own."""
    # this file is <root>/survival_em/verify/worker.py
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH")) if p)
    return env


class WorldsRows:
    """The Q rows for ``policy_class``, started in a worker process when ``jobs`` > 1.

    The worker is a fresh interpreter running this module (``python -m``), which writes the
    pickled rows to its stdout: unlike multiprocessing's spawn it never re-imports the
    caller's ``__main__`` (an unguarded script calling :func:`~survival_em.verify.cli.main`
    would run again), and unlike a fork it inherits no kernel threads. :meth:`take` returns
    the rows (waiting for the worker) and computes them in this process when no worker was
    started or it failed.
    """

    def __init__(self, policy_class: str, jobs: int) -> None:
        self.policy_class = policy_class
        self._proc: subprocess.Popen | None = None
        if jobs > 1:
            try:
                self._proc = subprocess.Popen(
                    [sys.executable, "-m", __name__, policy_class], env=_worker_env(),
                    stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                    stderr=subprocess.DEVNULL,  # a failure is redone here, with its traceback
                    start_new_session=True)  # its own process group: close() stops it whole
            except OSError:  # no process can be started here
                self._proc = None

    def take(self, timings) -> list:
        """The rows; their stages are appended to ``timings`` (tagged when from the worker)."""
        if self._proc is not None:
            out, _ = self._proc.communicate()  # stdout only: stderr is not piped
            ok = self._proc.returncode == 0
            self._proc = None
            if ok:
                rows, stages = pickle.loads(out)
                timings.stages.extend(s._replace(stage=s.stage + WORKER_TAG) for s in stages)
                return rows
        # no worker, or it failed: here (an error in the rows then surfaces with its traceback)
        from survival_em.verify.pomdp_checks import pomdp_checks

        return pomdp_checks(self.policy_class, timings=timings)

    def close(self) -> None:
        """Stop the worker if it still runs (a no-op when none does)."""
        if self._proc is not None:
            try:  # the whole group: a child left running would hold the pipe open
                os.killpg(self._proc.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):  # already gone
                self._proc.kill()
            self._proc.communicate()
            self._proc = None


if __name__ == "__main__":
    sys.stdout.buffer.write(pickle.dumps(_worlds(sys.argv[1])))
