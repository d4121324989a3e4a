"""The command line against a cluster started as separate ``dask scheduler`` / ``dask worker``
processes on 127.0.0.1 (random free ports, bounded waits, always stopped)."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from survival_em.sweep.cli import main
from survival_em.sweep.engine import format_csv
from survival_em.sweep.tasks import claims_sweep, run_batch

pytest.importorskip("distributed")
ROOT = Path(__file__).resolve().parents[2]
DASK = shutil.which("dask", path=str(Path(sys.executable).parent)) or shutil.which("dask")


def _env(**extra):
    env = dict(os.environ, PYTHONPATH=str(ROOT), **extra)
    env.pop("DASK_SCHEDULER_ADDRESS", None)
    env.update(extra)
    return env


def _stop(procs):
    # the workers first, while the scheduler still answers their goodbye (a worker stopped
    # after its scheduler waits for it: 15 s of teardown were measured), then the scheduler
    for p in reversed(procs):
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGTERM)  # its own session: the process and its children
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait(timeout=15)


@pytest.fixture(scope="module")
def scheduler_address(tmp_path_factory):
    if DASK is None:
        pytest.skip("no `dask` command")
    tmp = tmp_path_factory.mktemp("cluster")
    sched_file = tmp / "scheduler.json"
    procs = []

    def start(*args):
        log = open(tmp / f"{len(procs)}.log", "w")  # noqa: SIM115 (closed with the process)
        procs.append(subprocess.Popen([DASK, *args], env=_env(), stdout=log, stderr=subprocess.STDOUT,
                                      cwd=tmp, start_new_session=True))

    try:
        start("scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
              "--dashboard-address", "127.0.0.1:0", "--scheduler-file", str(sched_file))
        deadline = time.monotonic() + 60
        while not sched_file.exists() or not sched_file.read_text().strip():
            assert time.monotonic() < deadline, "the scheduler did not start in 60 s"
            assert procs[0].poll() is None, (tmp / "0.log").read_text()
            time.sleep(0.2)
        time.sleep(0.2)  # the file is written whole before it is read
        address = json.loads(sched_file.read_text())["address"]
        for _ in range(2):
            start("worker", "--scheduler-file", str(sched_file), "--host", "127.0.0.1", "--nthreads", "1",
                  "--no-nanny", "--no-dashboard", "--dashboard-address", "127.0.0.1:0")
        from distributed import Client

        with Client(address, timeout="30s") as c:
            c.wait_for_workers(2, timeout=60)
        yield address
    finally:
        _stop(procs)


def _cli(args, env, timeout=120):
    return subprocess.run([sys.executable, "-m", "survival_em.sweep", *args], env=env, cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)


def test_cli_on_a_running_cluster(scheduler_address, tmp_path, monkeypatch, capsys):
    models = "random:0-15:3,2"
    spec = claims_sweep(models, 2, 6, "C9,C11")
    rows = [r for _, rs in run_batch(spec.kind, spec.config, spec.tasks) for r in rs]
    expected = ",".join(spec.columns) + "\n" + format_csv(spec.columns, rows)
    args = ["claims", "--models", models, "--horizon", "2", "--iterations", "6", "--claims", "C9,C11",
            "--no-plot"]
    by_flag = _cli([*args, "--out", str(tmp_path / "a"), "--scheduler", scheduler_address], _env())
    assert by_flag.returncode == 0, by_flag.stderr
    assert "on 2 worker(s)" in by_flag.stdout
    monkeypatch.setenv("DASK_SCHEDULER_ADDRESS", scheduler_address)  # in this process: main()
    assert main([*args, "--out", str(tmp_path / "b")]) == 0
    assert "on 2 worker(s)" in capsys.readouterr().out
    for d in ("a", "b"):
        assert (tmp_path / d / "results.csv").read_text() == expected
        assert json.loads((tmp_path / d / "summary.json").read_text())["rows"] == 32


def test_cli_bad_arguments_exit_2(tmp_path, capsys):
    cases = [(["claims", "--models", "random:5-1:3,2", "--horizon", "2"], "`--models`"),
             (["claims", "--models", "random:0-3:3,2", "--horizon", "2", "--claims", "C9,C3"],
              "`claims[1]` is 'C3'"),
             (["grid", "--param", "colour=1,2", "--horizon", "3"], "`--param` is 'colour=1,2'"),
             (["sarsa", "--seeds", "0-1", "--episodes", "0"], "`--episodes` is 0")]
    for args, message in cases:
        assert main([*args, "--out", str(tmp_path / "x")]) == 2, args
        err = capsys.readouterr().err
        assert message in err, err
        assert not (tmp_path / "x").exists()
