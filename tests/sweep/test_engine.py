"""Sweeps on a LocalCluster of 2 worker processes: rows, order, errors, kills, resume."""

from __future__ import annotations

import json
import os
import signal

import numpy as np
import pytest

from survival_em.sweep.engine import SweepWarning, format_csv, read_journal, run_sweep
from survival_em.sweep.tasks import SweepError, claims_sweep, grid_sweep, run_batch

MODELS = "random:0-23:3,2"


def _expected_csv(spec) -> str:
    """The rows computed in this process, one task after the other, in the tasks' order."""
    rows = [r for _, rs in run_batch(spec.kind, spec.config, spec.tasks) for r in rs]
    return ",".join(spec.columns) + "\n" + format_csv(spec.columns, rows)


@pytest.fixture(scope="module")
def spec():
    return claims_sweep(MODELS, horizon=2, iterations=6, claims="C9,C11")


@pytest.fixture(scope="module")
def expected(spec):
    return _expected_csv(spec)


def test_sweep_on_two_worker_processes(client, spec, expected, tmp_path):
    assert len(client.scheduler_info()["workers"]) == 2
    res = run_sweep(spec, tmp_path, client=client, batch=3)
    assert (res.computed, res.skipped, res.total, res.workers) == (24, 0, 24, 2)
    assert (tmp_path / "results.csv").read_text() == expected
    keys = [(r["seed"], r["claim"]) for r in res.rows]
    assert keys == [(s, c) for s in range(24) for c in ("C9", "C11")]
    summary = json.loads((tmp_path / "summary.json").read_text())
    for claim in ("C9", "C11"):
        g = summary["groups"][claim]
        rows = [r for r in res.rows if r["claim"] == claim]
        assert g["rows"] == 24 and sum(g["counts"].values()) == 24
        for verdict, f in g["frequency"].items():
            assert f["k"] == sum(r["verdict"] == verdict for r in rows)
            assert f["ci95"][0] <= f["p"] <= f["ci95"][1]
        values = np.array([r["value"] for r in rows])
        assert g["values"]["value"]["quantiles"]["0.5"] == float(np.quantile(values, 0.5))
        assert g["values"]["value"]["quantiles"]["1"] == float(values.max())
    assert (tmp_path / "figure.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_same_sweep_same_csv_whatever_the_batching(client, spec, expected, tmp_path):
    run_sweep(spec, tmp_path / "a", client=client, batch=1, plot=False)
    run_sweep(spec, tmp_path / "b", client=client, batch=7, plot=False)
    assert (tmp_path / "a" / "results.csv").read_text() == expected
    assert (tmp_path / "b" / "results.csv").read_text() == expected


def test_a_task_that_raises_is_an_error_row(client, tmp_path):
    """battery_start = 9 > battery_max = 4: paper_grid raises; the other point runs."""
    spec = grid_sweep({"battery_max": [4], "battery_start": [2, 9]}, horizon=6, max_count=4)
    res = run_sweep(spec, tmp_path, client=client)
    assert [r["verdict"] for r in res.rows] == ["ok", "error"]
    assert "battery_start" in res.rows[1]["message"]
    ok = res.rows[0]
    assert ok["gap"] == ok["dp_log_survival"] - ok["vi_log_survival"]
    assert ok["dp_log_survival"] >= ok["vi_log_survival"] - 1e-12
    assert json.loads((tmp_path / "summary.json").read_text())["counts"] == {"error": 1, "ok": 1}


def test_killed_worker_loses_no_row(client, tmp_path):
    spec = claims_sweep("random:0-39:5,3", horizon=6, iterations=8, claims="C9,C11")
    killed = []

    def kill_one(key, rows):
        if not killed:
            pid = next(iter(client.run(os.getpid).values()))
            os.kill(pid, signal.SIGKILL)  # a worker process of this test's cluster
            killed.append(pid)

    res = run_sweep(spec, tmp_path, client=client, batch=1, on_result=kill_one)
    assert killed and res.computed == 40
    assert (tmp_path / "results.csv").read_text() == _expected_csv(spec)
    assert all(r["verdict"] != "error" for r in res.rows)
    assert killed[0] not in client.run(os.getpid).values()  # (the nanny restarts it, in its time)


def test_interrupt_then_resume(client, spec, expected, tmp_path):
    seen = []

    def interrupt(key, rows):
        seen.append(key)
        if len(seen) == 5:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_sweep(spec, tmp_path, client=client, batch=1, on_result=interrupt)
    done = read_journal(tmp_path / "journal.jsonl")
    assert len(done) >= 5 and set(seen) <= set(done)
    partial = (tmp_path / "results.csv").read_text().splitlines()
    order = [t.key for t in spec.tasks if t.key in done]
    assert [line.split('"')[1] for line in partial[1:]] == [k for k in order for _ in range(2)]
    with open(tmp_path / "journal.jsonl", "a") as f:
        f.write('{"key": "random:23:3,2", "rows": [')  # writes cut short by a kill
    with open(tmp_path / "results.csv", "a") as f:
        f.write('"random:23:3,2",23,C9,fin')
    with pytest.raises(SweepError, match="pass --resume"):
        run_sweep(spec, tmp_path, client=client)
    with pytest.warns(SweepWarning, match="cut short"):
        res = run_sweep(spec, tmp_path, client=client, resume=True)
    assert (res.skipped, res.computed) == (len(done), 24 - len(done))
    assert (tmp_path / "results.csv").read_text() == expected


def test_resume_refuses_another_sweep(client, spec, tmp_path):
    run_sweep(spec, tmp_path, client=client, plot=False)
    other = claims_sweep(MODELS, horizon=3, iterations=6, claims="C9,C11")
    with pytest.raises(SweepError, match="holds another sweep"):
        run_sweep(other, tmp_path, client=client, resume=True)


def test_refuses_workers_with_less_memory_than_a_task_needs(client, tmp_path):
    limit = min(w["memory_limit"] for w in client.scheduler_info()["workers"].values())
    spec = grid_sweep({"battery_max": [4]}, horizon=3)._replace(task_memory=limit + 1)
    with pytest.raises(SweepError, match=r"memory_limit .* GiB .* needs"):
        run_sweep(spec, tmp_path / "out", client=client)
    assert list(tmp_path.iterdir()) == []  # checked before the folder is made
