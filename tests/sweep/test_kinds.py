"""The task lists and what a task computes (no Dask): parsing, grid points, Sarsa, summary."""

from __future__ import annotations

import math

import numpy as np
import pytest

from survival_em.sweep.summary import summarize, write_figure
from survival_em.sweep.tasks import (
    SweepError,
    claims_sweep,
    grid_sweep,
    grid_task_memory,
    parse_param,
    parse_range,
    run_batch,
    sarsa_sweep,
)

SMALL_GRID = {"battery_max": 6, "battery_start": 4, "recharge": 3, "optimum": 3.0, "scale": 10.0}


def test_tasks_are_named_and_seeded_by_their_parameters():
    spec = claims_sweep("random:3-5:4,2,3", 4, 5, "C11,C9")
    assert [t.key for t in spec.tasks] == ["random:3:4,2,3", "random:4:4,2,3", "random:5:4,2,3"]
    assert [t.params for t in spec.tasks] == [{"seed": 3}, {"seed": 4}, {"seed": 5}]
    assert spec.config["claims"] == ["C9", "C11"]
    grid = grid_sweep([parse_param("poison=0.25,0.5"), parse_param("recharge=3,5")], horizon=4)
    assert [t.params for t in grid.tasks] == [
        {"poison_factor": p, "recharge": r} for p in (0.25, 0.5) for r in (3, 5)]
    assert len({t.key for t in grid.tasks}) == 4


@pytest.mark.parametrize("call, message", [
    (lambda: parse_range("--seeds", "4-2"), r"`--seeds` is '4-2': the range ends \(2\)"),
    (lambda: parse_range("--seeds", "x"), r"`--seeds` is 'x': expected A-B"),
    (lambda: claims_sweep("random:0-3:3", 2, 3), r"`--models` is 'random:0-3:3': sizes must be"),
    (lambda: claims_sweep("grid:0-3:3,2", 2, 3), r"`--models` is 'grid:0-3:3,2'"),
    (lambda: claims_sweep("random:0-3:3,2", 0, 3), r"`--horizon` is 0"),
    (lambda: parse_param("recharge=3,x"), r"`--param recharge`\[1\] is 'x': expected an integer"),
    (lambda: grid_sweep([("recharge", [3]), ("recharge", [5])], 3), r"`--param recharge` is given twice"),
    (lambda: sarsa_sweep("0-1", 10, params={"recharge": [3, 5]}), r"`--param recharge` has 2 values"),
])
def test_bad_arguments_name_themselves(call, message):
    with pytest.raises(SweepError, match=message):
        call()


def test_grid_point_outputs_and_memory():
    spec = grid_sweep({k: [v] for k, v in SMALL_GRID.items()}, horizon=8, max_count=5)
    ((key, (row,)),) = run_batch(spec.kind, spec.config, spec.tasks)
    assert row["verdict"] == "ok", row["message"]
    assert row["n_states"] == 9 * 9 * 8 * 7 * 3  # n·n(n − 1)·(E_max + 1)·3, n = 9 cells
    assert spec.task_memory == grid_task_memory(row["n_states"], 8)
    assert row["peak_traced_mb"] * 2**20 <= spec.task_memory
    assert row["gap"] == row["dp_log_survival"] - row["vi_log_survival"]
    assert row["vi_value"] <= row["vi_log_survival"] + 1e-12 <= row["dp_log_survival"] + 2e-12
    assert 0 <= row["battery_at_death_dp"] <= SMALL_GRID["battery_max"]


def test_summary_intervals():
    """Clopper–Pearson at k = 0: the upper bound solves (1 − p)^n = 0.025."""
    spec = claims_sweep("random:0-39:3,2", 2, 6, "C11")
    rows = [{"model": f"m{i}", "seed": i, "claim": "C11", "verdict": "pass", "residual": 0.0,
             "value": float(i % 4 == 0) * i} for i in range(40)]
    rows[7] = {**rows[7], "verdict": "error", "value": None}
    g = summarize(spec, rows)["groups"]["C11"]
    assert g["counts"] == {"error": 1, "pass": 39}
    lo, hi = g["frequency"]["error"]["ci95"]
    assert lo < 1 / 40 < hi
    values = np.array([r["value"] for r in rows if r["verdict"] != "error"])
    v = g["values"]["value"]
    assert v["n"] == 39 and v["positive"] == int(np.count_nonzero(values > 0))
    assert v["quantiles"]["0.5"] == float(np.median(values))
    lo50, hi50 = v["quantile_ci95"]["0.5"]
    assert lo50 <= v["quantiles"]["0.5"] <= hi50
    zero = summarize(spec, [{**r, "verdict": "pass"} for r in rows])["groups"]["C11"]["frequency"]["pass"]
    assert zero["p"] == 1.0 and math.isclose(zero["ci95"][0], 0.025 ** (1 / 40), rel_tol=1e-9)


@pytest.mark.slow
def test_sarsa_over_seeds(tmp_path):
    spec = sarsa_sweep("0-1", 40, eval_every=20, eval_episodes=20, exact_horizon=20, params=SMALL_GRID)
    out = run_batch(spec.kind, spec.config, spec.tasks)
    rows = [r for _, rs in out for r in rs]
    assert [(r["seed"], r["episodes"]) for r in rows] == [(s, e) for s in (0, 1) for e in (0, 20, 40)]
    for r in rows:
        assert r["verdict"] == "ok", r["message"]
        assert r["regret_log_survival"] >= -1e-12 and r["regret_expected_log_reward"] >= -1e-12
        assert r["median_lifetime"] <= r["optimum_median_lifetime"]
    assert rows[0]["log_survival"] == rows[3]["log_survival"]  # episode 0: Q = 0 for every seed
    summary = summarize(spec, rows)
    assert set(summary["groups"]) == {"episodes=0", "episodes=20", "episodes=40"}
    write_figure(spec, rows, tmp_path / "figure.png")
    assert (tmp_path / "figure.png").stat().st_size > 1000
