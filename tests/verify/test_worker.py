"""The built-in worlds' rows in a worker process (survival_em.verify.worker): the same rows
as in the main process, and a fallback to the main process when the worker cannot run."""

import math
import sys

import pytest

from survival_em.verify import worker
from survival_em.verify.timing import Timings


def _same(a, b):
    assert (a.id, a.statement, a.passed, a.finding, a.tolerance) == \
        (b.id, b.statement, b.passed, b.finding, b.tolerance)
    assert a.residual == b.residual or (math.isnan(a.residual) and math.isnan(b.residual))


@pytest.mark.slow
def test_worker_rows_equal_the_rows_computed_here():
    from survival_em.verify.pomdp_checks import pomdp_checks

    timings = Timings()
    rows = worker.WorldsRows("memoryless", jobs=2).take(timings)
    here = pomdp_checks("memoryless")
    assert [r.id for r in rows] == [r.id for r in here] == [f"Q{i}" for i in range(1, 9)]
    for a, b in zip(rows, here, strict=True):
        _same(a, b)
    assert timings.stages and all(s.stage.endswith(worker.WORKER_TAG) for s in timings.stages)


def _fake_rows(calls):
    def fake(policy_class, timings=None):
        calls.append(policy_class)
        return ["computed here"]
    return fake


def test_a_failing_worker_falls_back_to_this_process(monkeypatch, tmp_path):
    import survival_em.verify.pomdp_checks as pc

    calls = []
    monkeypatch.setattr(pc, "pomdp_checks", _fake_rows(calls))
    failing = tmp_path / "python"
    failing.write_text("#!/bin/sh\nexit 3\n")
    failing.chmod(0o755)
    monkeypatch.setattr(sys, "executable", str(failing))
    timings = Timings()
    assert worker.WorldsRows("fsc:2", jobs=2).take(timings) == ["computed here"]
    assert calls == ["fsc:2"] and not timings.stages


def test_no_worker_is_started_with_one_job_or_when_none_can_start(monkeypatch, tmp_path):
    import survival_em.verify.pomdp_checks as pc

    calls = []
    monkeypatch.setattr(pc, "pomdp_checks", _fake_rows(calls))
    one = worker.WorldsRows("memoryless", jobs=1)
    assert one._proc is None and one.take(Timings()) == ["computed here"]
    monkeypatch.setattr(sys, "executable", str(tmp_path / "no-such-python"))
    missing = worker.WorldsRows("memoryless", jobs=2)
    assert missing._proc is None and missing.take(Timings()) == ["computed here"]
    assert calls == ["memoryless", "memoryless"]


def test_close_stops_a_running_worker(monkeypatch, tmp_path):
    sleeper = tmp_path / "python"
    sleeper.write_text("#!/bin/sh\nsleep 30\n")
    sleeper.chmod(0o755)
    monkeypatch.setattr(sys, "executable", str(sleeper))
    rows = worker.WorldsRows("memoryless", jobs=2)
    proc = rows._proc
    rows.close()
    assert proc.returncode is not None and rows._proc is None


def test_jobs_option(monkeypatch):
    from survival_em.verify.cli import build_parser

    assert build_parser().parse_args(["--jobs", "1"]).jobs == 1
    monkeypatch.setattr(worker.os, "sched_getaffinity", lambda pid: {0})
    assert worker.default_jobs() == 1
    monkeypatch.setattr(worker.os, "sched_getaffinity", lambda pid: {0, 1, 2})
    assert worker.default_jobs() == 2
    with pytest.raises(SystemExit):
        build_parser().parse_args(["--jobs", "0"])


def test_the_worker_imports_this_package(monkeypatch, tmp_path):
    """The worker's PYTHONPATH starts with the folder holding this survival_em (a process
    that found the package by a path of its own still runs the same code in the worker)."""
    import os

    import survival_em

    monkeypatch.setenv("PYTHONPATH", str(tmp_path))
    parts = worker._worker_env()["PYTHONPATH"].split(os.pathsep)
    assert parts == [os.path.dirname(os.path.dirname(os.path.abspath(survival_em.__file__))),
                     str(tmp_path)]
