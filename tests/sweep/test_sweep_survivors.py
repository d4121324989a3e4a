"""Tests for the survivors of the mutation run over ``survival_em/sweep/`` (tests/MUTATION.md).

Everything here runs in this process (a thread-only LocalCluster for the engine), so that the
code a worker process would run is seen too: the specs' exact columns and configs, the command
line's defaults, help and report, what a task computes against the library called directly,
the figures' contents, and a whole sweep's files.
"""

from __future__ import annotations

import contextlib
import json
import math
import re
import sys
from pathlib import Path

import numpy as np
import pytest

from survival_em.sweep import cli, engine, summary, tasks
from survival_em.sweep.claims import check_model_claims, model_runs
from survival_em.sweep.engine import SweepPlan, SweepResult, format_csv, run_sweep
from survival_em.sweep.summary import summarize, write_figure
from survival_em.sweep.tasks import (
    SweepError,
    claims_sweep,
    error_rows,
    grid_sweep,
    grid_task_memory,
    run_batch,
    sarsa_sweep,
)

distributed = pytest.importorskip("distributed")

SMALL_GRID = {"battery_max": 6, "battery_start": 4, "recharge": 3, "optimum": 3.0, "scale": 10.0}
CLAIM_COLUMNS = ("model", "seed", "claim", "verdict", "residual", "value", "message")


# -- the specs -------------------------------------------------------------------------------

def test_specs_columns_configs_and_defaults():
    c = claims_sweep("random:0-1:3,2", 3, 4)
    assert (c.kind, c.columns, c.task_memory, c.rows_per_task) == ("claims", CLAIM_COLUMNS, 0, 2)
    assert c.config == {"models": "random:0-1:3,2", "sizes": [3, 2], "horizon": 3, "iterations": 4,
                        "claims": ["C9", "C11"]}
    g = grid_sweep({"recharge": [3, 5], "battery_max": [6]}, horizon=4)
    assert g.kind == "grid" and g.config == {"grid": {"recharge": [3, 5], "battery_max": [6]},
                                             "horizon": 4, "max_count": 20}
    assert g.columns == ("point", "recharge", "battery_max", "verdict", "n_states",
                         "uniform_median_lifetime", "vi_value", "vi_log_survival", "dp_log_survival",
                         "gap", "battery_at_death_dp", "battery_at_death_vi", "peak_traced_mb", "message")
    # paper_grid's S = n·n(n − 1)·(E_max + 1)·3 with n = 3·3 cells, the largest E_max of the points
    assert g.task_memory == grid_task_memory(9 * 9 * 8 * 7 * 3, 4)
    tall = grid_sweep({"width": [2], "height": [4, 2], "battery_max": [6]}, horizon=4)
    assert tall.task_memory == grid_task_memory(8 * 8 * 7 * 7 * 3, 4)
    s = sarsa_sweep("2-4", 30, params=SMALL_GRID)
    assert s.kind == "sarsa"
    assert s.config == {"seeds": "2-4", "episodes": 30, "eval_every": 3, "eval_episodes": 1000,
                        "exact_horizon": 200, "grid": SMALL_GRID}
    assert s.columns == ("seed", "episodes", "verdict", "median_lifetime", "mean_lifetime",
                         "log_survival", "regret_log_survival", "regret_expected_log_reward",
                         "battery_mean", "simulated_median_lifetime", "optimum_median_lifetime",
                         "message")
    assert s.task_memory == grid_task_memory(9 * 9 * 8 * 7 * 3, 200) and s.rows_per_task == 12
    with pytest.raises(SweepError, match=r"^`--seeds` is 'x'"):
        sarsa_sweep("x", 30)


# -- what a task computes, in this process ---------------------------------------------------

def test_claims_task_rows_are_the_checks_of_the_seeded_model():
    from survival_em.worlds.catalog import load_model_spec

    spec = claims_sweep("random:0-1:3,2", 3, 4, "C9,C11")
    out = run_batch(spec.kind, spec.config, spec.tasks)
    assert [k for k, _ in out] == ["random:0:3,2", "random:1:3,2"]
    for seed, (_, rows) in enumerate(out):
        model = load_model_spec("random", {"seed": seed, "sizes": [3, 2]})
        want = check_model_claims(model_runs(model, 3, 4, seed, ("C9", "C11")), ("C9", "C11"))
        assert rows == [{"model": f"random:{seed}:3,2", "seed": seed, **r._asdict()} for r in want]
        assert all(type(r["value"]) is float and type(r["residual"]) is float for r in rows)


def test_a_task_that_raises_gives_its_error_rows():
    from survival_em.worlds.catalog import load_model_spec

    config = claims_sweep("random:0-1:3,2", 3, 4, "C9,C11").config
    with pytest.raises(Exception) as info:
        load_model_spec("random", {"seed": -1, "sizes": [3, 2]})
    msg = f"{type(info.value).__name__}: {info.value}"
    ((key, rows),) = run_batch("claims", config, [("k", {"seed": -1})])
    assert key == "k" and rows == [{"model": "random:-1:3,2", "seed": -1, "claim": c, "verdict": "error",
                                    "message": msg} for c in ("C9", "C11")]
    assert error_rows("grid", {}, {"recharge": 3, "optimum": 2.5}, "m") == [
        {"point": "recharge=3,optimum=2.5", "recharge": 3, "optimum": 2.5, "verdict": "error",
         "message": "m"}]
    assert error_rows("sarsa", {}, {"seed": 7}, "m") == [{"seed": 7, "verdict": "error", "message": "m"}]
    assert tasks._clean({"a": np.float64(0.5), "b": np.int64(3), "c": None}) == {"a": 0.5, "b": 3, "c": None}
    assert type(tasks._clean({"b": np.int64(3)})["b"]) is int


def test_grid_task_row_message_and_quiet(capsys):
    spec = grid_sweep({k: [v] for k, v in SMALL_GRID.items()}, horizon=6, max_count=5)
    ((key, (row,)),) = run_batch(spec.kind, spec.config, spec.tasks)
    assert key == spec.tasks[0].key
    assert row["verdict"] == "ok" and row["message"] == ""
    assert tuple(row) == spec.columns  # every column, by name, in the CSV's order
    assert row["point"] == "battery_max=6,battery_start=4,recharge=3,optimum=3.0,scale=10.0"
    cap = capsys.readouterr()
    assert cap.out == "" and cap.err == ""  # progress=False everywhere on a worker


def test_sarsa_task_rows_are_the_experiments_checkpoints():
    from survival_em.rl.experiment import run_experiment
    from survival_em.worlds.grid import paper_grid

    spec = sarsa_sweep("3-3", 4, eval_every=2, eval_episodes=3, exact_horizon=6, params=SMALL_GRID)
    ((key, rows),) = run_batch(spec.kind, spec.config, spec.tasks)
    res = run_experiment(paper_grid(**SMALL_GRID), 4, 3, eval_every=2, eval_episodes=3, exact_horizon=6,
                         progress=False)
    assert key == "seed=3" and [r["episodes"] for r in rows] == [0, 2, 4]
    for r, cp in zip(rows, res.checkpoints, strict=True):
        ex = cp.exact
        assert r == {"seed": 3, "episodes": cp.episodes, "verdict": "ok",
                     "median_lifetime": ex.median_lifetime, "mean_lifetime": ex.mean_lifetime,
                     "log_survival": ex.log_survival, "regret_log_survival": ex.regret_log_survival,
                     "regret_expected_log_reward": ex.regret_expected_log_reward,
                     "battery_mean": ex.battery_mean,
                     "simulated_median_lifetime": cp.simulated.median_lifetime,
                     "optimum_median_lifetime": res.optimum.median_lifetime, "message": ""}


# -- the summary -----------------------------------------------------------------------------

def test_summary_keys_and_groups():
    spec = claims_sweep("random:0-3:3,2", 2, 3, "C9,C11")
    rows = [{"claim": c, "verdict": v, "value": x, "residual": 0.0}
            for c, v, x in [("C9", "finding", 2.0), ("C9", "pass", 0.0), ("C11", "pass", 0.0),
                            ("C11", "error", None)]]
    s = summarize(spec, rows)
    assert list(s) == ["kind", "config", "rows", "counts", "confidence", "groups"]
    assert s["counts"] == {"error": 1, "finding": 1, "pass": 2} and s["confidence"] == 0.95
    assert s["groups"]["C9"]["values_of_findings"]["n"] == 1
    assert s["groups"]["C9"]["values_of_findings"]["mean"] == 2.0
    assert "values_of_findings" not in s["groups"]["C11"]
    assert summary.value_summary(np.array([])) == {"n": 0}
    x = np.array([1.0, -2.0, 4.0, 0.5, 0.0] * 4)
    v = summary.value_summary(x)
    assert list(v) == ["n", "mean", "positive", "quantiles", "quantile_ci95"] and v["mean"] == 0.7
    assert v["positive"] == 12  # 0.5 counts, 0 does not
    from scipy.stats import quantile_test

    for p in (0.5, 0.9, 0.99):
        ci = quantile_test(x, q=float(np.quantile(x, p)), p=p).confidence_interval(0.95)
        np.testing.assert_array_equal(v["quantile_ci95"][f"{p:g}"], [ci.low, ci.high])
    assert list(s["groups"]["C9"]["frequency"]["pass"]) == ["k", "n", "p", "ci95"]
    passed = s["groups"]["C9"]["frequency"]["pass"]
    assert (passed["k"], passed["n"]) == (1, 2)
    g = grid_sweep({"recharge": [3]}, 3)
    assert list(summarize(g, [{"verdict": "ok"}])["groups"]) == ["all"]
    sp = sarsa_sweep("0-1", 4, params=SMALL_GRID)
    srows = [{"seed": 0, "episodes": 2, "verdict": "ok"}, {"seed": 0, "episodes": 0, "verdict": "ok"},
             {"seed": 1, "verdict": "error"}]
    groups = summarize(sp, srows)["groups"]
    assert list(groups) == ["episodes=0", "episodes=2", "errors"]
    assert [groups[k]["rows"] for k in groups] == [1, 1, 1]


class _Saved:
    """Figure.savefig replaced: keeps the figure and the call's arguments."""

    def __init__(self, monkeypatch):
        from matplotlib.figure import Figure

        self.calls = []
        monkeypatch.setattr(Figure, "savefig", lambda fig, path, **kw: self.calls.append((fig, path, kw)))


def _titles(fig):
    return [(ax.get_title(), ax.title.get_fontsize()) for ax in fig.axes if ax.get_visible()]


def test_claims_figure_contents(monkeypatch, tmp_path):
    from survival_em.verify.claims import CLAIMS

    saved = _Saved(monkeypatch)
    spec = claims_sweep("random:0-3:3,2", 2, 3, "C9,C10,C11,C1")  # 4 claims: 2 rows of 3 axes
    values = {"C1": [0.0, 0.0], "C9": [0.01, 1.0, 0.0], "C10": [], "C11": [1e-3, 0.0]}
    rows = [{"claim": c, "verdict": "pass", "value": x} for c, xs in values.items() for x in xs]
    rows.append({"claim": "C9", "verdict": "error", "value": 5.0})
    write_figure(spec, rows, tmp_path / "f.png")
    ((fig, path, kw),) = saved.calls
    assert path == tmp_path / "f.png" and kw == {"dpi": 110}
    assert tuple(fig.get_size_inches()) == pytest.approx((3 * 4.2, 0.5 + 3.3 * 2))
    axes = fig.axes
    assert len(axes) == 6 and [ax.get_visible() for ax in axes] == [True] * 4 + [False] * 2
    assert _titles(fig) == [("C1: 0 of 2 values > 0 (max 0)", 9), ("C9: 2 of 3 values > 0 (max 1)", 9),
                            ("C10: 0 of 0 values > 0 (max 0)", 9), ("C11: 1 of 2 values > 0 (max 0.001)", 9)]
    assert fig._suptitle.get_text() == "random:0-3:3,2, T = 2, K = 3: the values > 0"
    assert fig._suptitle.get_fontsize() == 10
    for ax, c in zip(axes, ["C1", "C9", "C10", "C11"], strict=False):
        assert ax.get_xlabel() == "log10 value (nats)" and ax.get_ylabel() == "models"
        patches = ax.patches
        n_pos = sum(x > 0 for x in values[c])
        assert len(patches) == (40 if n_pos else 0)
        if n_pos:
            assert sum(p.get_height() for p in patches) == n_pos
            low = np.log10(min(x for x in values[c] if x > 0)) - (0.5 if n_pos == 1 else 0.0)
            assert patches[0].get_x() == pytest.approx(low)  # numpy's range of one value: ± 0.5
        lines = ax.get_lines()
        if CLAIMS[c].finding:
            (line,) = lines
            assert line.get_xdata()[0] == pytest.approx(np.log10(CLAIMS[c].tolerance))
            assert line.get_linestyle() == ":" and line.get_color() == "k"
            (text,) = ax.get_legend().get_texts()
            assert text.get_text() == f"tolerance {CLAIMS[c].tolerance:g}" and text.get_fontsize() == 7
        else:
            assert lines == [] and ax.get_legend() is None


def test_grid_figure_contents(monkeypatch, tmp_path):
    saved = _Saved(monkeypatch)
    spec = grid_sweep({"recharge": [3, 5, 7], "battery_max": [6], "optimum": [2.0, 3.0, 4.0, 5.0]}, horizon=4)
    rows = [{"point": "p", "recharge": r, "battery_max": 6, "optimum": o, "verdict": "ok",
             "uniform_median_lifetime": 2.0 * r, "gap": None if r == 5 else o / 10,
             "battery_at_death_dp": 1.5}
            for r in (3, 5, 7) for o in (2.0, 3.0, 4.0, 5.0)]
    rows.insert(1, {"point": "bad", "recharge": 9, "optimum": 9.0, "verdict": "error"})
    write_figure(spec, rows, tmp_path / "f.png")
    ((fig, _, kw),) = saved.calls
    assert kw == {"dpi": 110}
    assert tuple(fig.get_size_inches()) == pytest.approx((3 * 4.2, 0.5 + 3.3 * 13 / 8))
    assert _titles(fig) == [("uniform_median_lifetime", 9), ("gap", 9), ("battery_at_death_dp", 9)]
    assert fig._suptitle.get_text() == "paper_grid(battery_max=6), T = 4"
    assert fig._suptitle.get_fontsize() == 9
    ok = [r for r in rows if r["verdict"] == "ok"]
    for ax, col in zip(fig.axes, ("uniform_median_lifetime", "gap", "battery_at_death_dp"), strict=True):
        widths = [p.get_width() for p in ax.patches]
        want = [np.nan if r[col] is None else r[col] for r in ok]
        np.testing.assert_array_equal(widths, want)
        labels = [t.get_text() for t in ax.get_yticklabels()]
        assert labels == [f"recharge={r['recharge']},optimum={r['optimum']}" for r in ok]
        assert {t.get_fontsize() for t in ax.get_yticklabels()} == {6}
    # nothing varied: a bar is labelled by its point
    one = grid_sweep({"recharge": [3]}, horizon=4)
    write_figure(one, [{"point": "recharge=3", "recharge": 3, "verdict": "ok"}], tmp_path / "g.png")
    fig = saved.calls[-1][0]
    assert [t.get_text() for t in fig.axes[0].get_yticklabels()] == ["recharge=3"]
    assert tuple(fig.get_size_inches()) == pytest.approx((12.6, 3.8))


def test_sarsa_figure_contents(monkeypatch, tmp_path):
    saved = _Saved(monkeypatch)
    spec = sarsa_sweep("0-2", 4, eval_every=2, params=SMALL_GRID)
    med = {(s, e): 10.0 * s + e for s in range(3) for e in (0, 2, 4)}
    rows = [{"seed": s, "episodes": e, "verdict": "ok", "median_lifetime": m, "log_survival": -m / 10,
             "optimum_median_lifetime": 30.0} for (s, e), m in med.items()]
    rows.append({"seed": 9, "verdict": "error", "episodes": None})
    write_figure(spec, rows, tmp_path / "f.png")
    ((fig, _, kw),) = saved.calls
    assert kw == {"dpi": 110} and tuple(fig.get_size_inches()) == pytest.approx((8.4, 3.8))
    assert _titles(fig) == [("exact median_lifetime of the frozen policy", 9),
                            ("exact log_survival of the frozen policy", 9)]
    assert fig._suptitle.get_text() == "Sarsa(λ) over seeds 0-2" and fig._suptitle.get_fontsize() == 10
    for ax, col in zip(fig.axes, ("median_lifetime", "log_survival"), strict=True):
        assert ax.get_xlabel() == "training episodes"
        x = {e: np.array([r[col] for r in rows[:-1] if r["episodes"] == e]) for e in (0, 2, 4)}
        median, *rest = ax.get_lines()
        np.testing.assert_array_equal(median.get_xdata(), [0, 2, 4])
        np.testing.assert_allclose(median.get_ydata(), [np.median(x[e]) for e in (0, 2, 4)])
        assert median.get_label() == "median over seeds" and median.get_color() == "tab:blue"
        if col == "median_lifetime":
            (opt,) = rest
            assert opt.get_ydata()[0] == 30.0 and opt.get_linestyle() == "--"
            assert opt.get_label() == "survival DP" and opt.get_color() == "k"
        else:
            assert rest == []
        bands = ax.collections
        assert [b.get_label() for b in bands] == ["min–max", "10–90 %"]
        assert [b.get_alpha() for b in bands] == [0.15, 0.35]
        for band, (lo, hi) in zip(bands, [(0.0, 1.0), (0.1, 0.9)], strict=True):
            verts = band.get_paths()[0].vertices
            top = {round(v[0], 9): v[1] for v in verts[1:4]}  # the lower edge, left to right
            assert top == pytest.approx({e: np.quantile(x[e], lo) for e in (0, 2, 4)})
            assert verts[:, 1].max() == pytest.approx(max(np.quantile(x[e], hi) for e in (0, 2, 4)))
        assert [t.get_fontsize() for t in ax.get_legend().get_texts()] == [7] * (2 + len(ax.get_lines()))
    # no optimum: no line; an episode with no finite value: NaN quantiles, no crash
    rows2 = [{**r, "optimum_median_lifetime": None} for r in rows[:-1]]
    rows2.append({"seed": 0, "episodes": 6, "verdict": "ok", "median_lifetime": None, "log_survival": None})
    write_figure(spec, rows2, tmp_path / "g.png")
    fig = saved.calls[-1][0]
    assert len(fig.axes[0].get_lines()) == 1
    assert np.isnan(fig.axes[0].get_lines()[0].get_ydata()[-1])


# -- the command line ------------------------------------------------------------------------

COMMON = {"out": "o", "scheduler": None, "workers": None, "resume": False, "batch": None,
          "progress": None, "plot": True, "max_memory": None, "plan": False}


def test_cli_defaults_and_flags():
    p = cli.build_parser()
    a = p.parse_args(["claims", "--out", "o", "--models", "random:0-1:3,2", "--horizon", "3"])
    assert vars(a) == {"kind": "claims", **COMMON, "models": "random:0-1:3,2", "horizon": 3,
                       "iterations": 6, "claims": "C9,C11"}
    a = p.parse_args(["grid", "--out", "o", "--horizon", "3"])
    assert vars(a) == {"kind": "grid", **COMMON, "param": [], "horizon": 3, "max_count": 20}
    a = p.parse_args(["sarsa", "--out", "o", "--seeds", "0-1", "--episodes", "5"])
    assert vars(a) == {"kind": "sarsa", **COMMON, "seeds": "0-1", "episodes": 5, "eval_every": None,
                       "eval_episodes": 1000, "exact_horizon": 200, "param": []}
    a = p.parse_args(["grid", "--out", "o", "--horizon", "3", "--param", "recharge=3",
                      "--param", "poison=0.5",
                      "--workers", "2", "--batch", "4", "--resume", "--plan", "--progress", "--no-plot",
                      "--max-memory", "2K", "--max-count", "7", "--scheduler", "tcp://h:1"])
    assert vars(a) == {"kind": "grid", "out": "o", "scheduler": "tcp://h:1", "workers": 2, "resume": True,
                       "batch": 4, "progress": True, "plot": False, "max_memory": 2048.0, "plan": True,
                       "param": ["recharge=3", "poison=0.5"], "horizon": 3, "max_count": 7}
    a = p.parse_args(["sarsa", "--out", "o", "--seeds", "0-1", "--episodes", "5", "--eval-every", "2",
                      "--eval-episodes", "3", "--exact-horizon", "9", "--no-progress"])
    assert (a.eval_every, a.eval_episodes, a.exact_horizon, a.progress) == (2, 3, 9, False)
    for argv in (["claims", "--models", "m", "--horizon", "3"], ["grid", "--out", "o"],
                 ["claims", "--out", "o", "--models", "m"],
                 ["sarsa", "--out", "o", "--episodes", "3"], ["sarsa", "--out", "o", "--seeds", "0-1"],
                 ["claims", "--out", "o", "--horizon", "3"], ["--out", "o"]):
        with pytest.raises(SystemExit) as info:
            p.parse_args(argv)
        assert info.value.code == 2


def _help(parser) -> str:
    return " ".join(parser.format_help().split())


def test_cli_help_says_what_each_option_does():
    p = cli.build_parser()
    top = _help(p)
    assert top.startswith("usage: python -m survival_em.sweep [-h] {claims,grid,sarsa} ...")
    assert "Sweeps over models, grid parameters or seeds, on Dask." in top
    for say in ("claims claims over seeded random models", "grid paper_grid parameter sweeps",
                "sarsa the paper's Sarsa experiment over seeds"):
        assert say in top
    subs = p._subparsers._group_actions[0].choices
    common = [
        "--out OUT output directory (results.csv, summary.json, ...)",
        "--scheduler SCHEDULER a running Dask scheduler, tcp://HOST:PORT (default: $DASK_SCHEDULER_ADDRESS, "
        "else a LocalCluster)",
        "--workers WORKERS LocalCluster worker processes (default: one per core)",
        "--resume finish the sweep in --out, skipping what is done",
        "--batch BATCH tasks per Dask task",
        "--progress, --no-progress progress bar (default: when stderr is a terminal)",
        "--plot, --no-plot write figure.png",
        "--max-memory SIZE refuse (exit 2) a sweep whose results would take more than SIZE in this process, "
        "e.g. 8G (default: the memory available); 'unlimited' insists",
        "--plan check everything, print the tasks and what --out holds, and exit: nothing is created or "
        "connected to",
    ]
    own = {"claims": ["--models MODELS random:A-B:S,A[,O]", "--horizon HORIZON", "--iterations ITERATIONS",
                      "--claims CLAIMS comma-separated, of C1,C2,C4,C5,C7,C8,C9,C10,C11"],
           "grid": ["--param PARAM KEYWORD=V1,V2,... (repeatable)", "--horizon HORIZON",
                    "--max-count MAX_COUNT cap of grid_lifetime_stats' counters"],
           "sarsa": ["--seeds SEEDS A-B", "--episodes EPISODES", "--eval-every EVAL_EVERY",
                     "--eval-episodes EVAL_EPISODES", "--exact-horizon EXACT_HORIZON",
                     "--param PARAM paper_grid KEYWORD=VALUE (repeatable)"]}
    for kind, sub in subs.items():
        text = _help(sub)
        assert text.startswith(f"usage: python -m survival_em.sweep {kind} [-h] --out OUT")
        for say in common + own[kind]:
            assert say in text, (kind, say)


def _result(seconds):
    s = {"groups": {"C9": {"frequency": {"finding": {"k": 1, "n": 4, "p": 0.25, "ci95": [0.00631, 0.8059]},
                                         "pass": {"k": 3, "n": 4, "p": 0.75, "ci95": [0.1941, 0.99369]}},
                           "values": {"value": {"n": 4, "quantiles": {"0.5": 1.25, "0.99": 2.9712, "1": 3.0},
                                                "quantile_ci95": {"0.5": [0.0, 3.0]}, "positive": 3},
                                      "residual": {"n": 0}}}},
         "task_memory_bytes": 3 * 2**29}
    return SweepResult(Path("out/d"), [], 4, 2, 6, seconds, 3, s)


def test_cli_report_lines(capsys):
    cli._report(_result(2.0))
    assert capsys.readouterr().out.splitlines() == [
        "4 tasks computed, 2 found done, of 6, in 2.0 s on 3 worker(s): 2.0 tasks/s",
        "C9: finding 1/4 = 0.25 [0.00631, 0.806], pass 3/4 = 0.75 [0.194, 0.994]",
        "  value: median 1.25 (95% CI 0..3), 99% 2.971, max 3, 3/4 > 0",
        "memory allowed per task: 1.50 GiB (checked against each worker's memory_limit before the sweep)",
        f"outputs in {Path('out/d')}"]
    r = _result(0.0)
    del r.summary["task_memory_bytes"]
    cli._report(r)
    out = capsys.readouterr().out.splitlines()
    assert out[0] == "4 tasks computed, 2 found done, of 6, in 0.0 s on 3 worker(s)"
    assert len(out) == 4 and not any(line.startswith("memory") for line in out)


def test_cli_plan_line(capsys):
    spec = claims_sweep("random:0-1:3,2", 3, 4)
    plan = SweepPlan(Path("d"), range(1234), {0: [], 1: []}, True, 0, 3 * 2**20, ("tcp://h:1", "--scheduler"),
                     None)
    cli._print_plan(spec, plan, 5)
    assert capsys.readouterr().out == (
        f"claims: 1,234 tasks, 1,232 to run on the cluster at tcp://h:1, 5 per batch; resumes the sweep in "
        f"{Path('d')} (2 tasks done); results about 3.0 MiB in this process\n")
    cli._print_plan(spec, plan._replace(scheduler=None, workers=3, resume=False, done={}), None)
    assert capsys.readouterr().out == (
        f"claims: 1,234 tasks, 1,234 to run on a LocalCluster of 3 worker(s), default batches; starts a new "
        f"sweep in {Path('d')}; results about 3.0 MiB in this process\n")
    cli._print_plan(spec, plan._replace(scheduler=None, workers=None), None)
    assert "on a LocalCluster of one worker per core, default" in capsys.readouterr().out


def test_cli_errors_are_one_line_with_the_status(tmp_path, capsys, monkeypatch):
    out = tmp_path / "o"
    assert cli.main(["claims", "--out", str(out), "--models", "random:0-1:3,2", "--horizon", "0"]) == 2
    err = capsys.readouterr().err
    assert err == "python -m survival_em.sweep claims: error: `--horizon` is 0: expected an integer >= 1\n"
    assert cli.main(["claims", "--out", str(out), "--models", "random:0-1:3,2", "--horizon", "2",
                     "--plan"]) == 0
    assert capsys.readouterr().out.startswith("claims: 2 tasks, 2 to run on ")
    assert not out.exists()


# -- a whole sweep, on threads of this process -----------------------------------------------

@contextlib.contextmanager
def _thread_cluster(n_workers: int, threads_per_worker: int):
    """A client on a LocalCluster of worker threads in this process (its dashboard on a free port)."""
    with distributed.LocalCluster(n_workers=n_workers, threads_per_worker=threads_per_worker,
                                  processes=False, dashboard_address=":0", silence_logs=40) as cluster, \
            distributed.Client(cluster) as c:
        c.wait_for_workers(n_workers, timeout=60)
        yield c


@pytest.fixture(scope="module")
def threads():
    with _thread_cluster(1, 1) as c:
        yield c


def _lines(path: Path) -> list[str]:
    return path.read_text(encoding="utf-8").splitlines()


def test_a_claims_sweep_writes_every_file(threads, tmp_path):
    spec = claims_sweep("random:0-2:3,2", 3, 4, "C9,C11")
    want = [r for _, rows in run_batch(spec.kind, spec.config, spec.tasks) for r in rows]
    seen = []
    res = run_sweep(spec, tmp_path / "d", client=threads, progress=False,
                    on_result=lambda key, rows: seen.append((key, rows)))
    d = tmp_path / "d"
    assert res.out_dir == d and (res.computed, res.skipped, res.total, res.workers) == (3, 0, 3, 1)
    assert res.rows == want and res.seconds > 0
    assert sorted(seen) == [(t.key, [r for r in want if r["model"] == t.key]) for t in spec.tasks]
    assert (d / "results.csv").read_text(encoding="utf-8") == ",".join(CLAIM_COLUMNS) + "\n" + format_csv(
        CLAIM_COLUMNS, want)
    journal = [json.loads(line) for line in _lines(d / "journal.jsonl")]
    assert sorted(journal, key=lambda e: e["key"]) == [
        {"key": t.key, "rows": [r for r in want if r["model"] == t.key]} for t in spec.tasks]
    summary_ = json.loads((d / "summary.json").read_text())
    assert summary_ == {**json.loads(json.dumps(summarize(spec, want))), "tasks_done": 3, "tasks_total": 3}
    assert res.summary["tasks_done"] == 3 and (d / "figure.png").stat().st_size > 1000
    assert sorted(p.name for p in d.iterdir()) == ["figure.png", "journal.jsonl", "results.csv",
                                                    "summary.json", "sweep.json"]
    again = run_sweep(spec, d, client=threads, progress=False, resume=True, plot=False)
    assert (again.computed, again.skipped, again.rows) == (0, 3, want)
    with pytest.raises(SweepError):  # a finished folder is not overwritten without --resume
        run_sweep(spec, d, client=threads, progress=False)


def test_a_batch_that_fails_gives_error_rows(threads, tmp_path, monkeypatch):
    def broken(kind, config, ts):
        raise RuntimeError("boom")

    monkeypatch.setattr(engine, "run_batch", broken)
    spec = sarsa_sweep("0-1", 4, params=SMALL_GRID)
    res = run_sweep(spec, tmp_path / "d", client=threads, progress=False, plot=False)
    assert res.rows == [{"seed": s, "verdict": "error", "message": "RuntimeError: boom"} for s in (0, 1)]
    assert res.summary["task_memory_bytes"] == spec.task_memory
    csv_rows = _lines(tmp_path / "d" / "results.csv")[1:]
    assert csv_rows == [f"{s},,error,,,,,,,,,RuntimeError: boom" for s in (0, 1)]


def test_memory_of_the_workers_is_checked(threads, tmp_path):
    ((address, info),) = threads.scheduler_info()["workers"].items()
    limit = info["memory_limit"]
    spec = claims_sweep("random:0-0:3,2", 2, 3)
    engine._check_memory(spec._replace(task_memory=limit), threads)  # enough: no error
    engine._check_memory(spec._replace(task_memory=1), threads)
    want = (f"worker {address} has memory_limit {limit / 2**30:.2f} GiB for 1 thread(s); a claims task "
            f"needs {(limit + 2**30) / 2**30:.2f} GiB (grid_task_memory): start workers with --memory-limit, "
            "or fewer threads / workers")
    with pytest.raises(SweepError) as info_:
        engine._check_memory(spec._replace(task_memory=limit + 2**30), threads)
    assert str(info_.value) == want
    assert math.isfinite(limit) and limit > 2**30


# -- the claims' arithmetic, on runs made up by hand -----------------------------------------

def _record(**kw):
    from types import SimpleNamespace

    return SimpleNamespace(**kw)


def _made_up_runs(uniform=-3.0, vi_value=-0.5, vi_log=-1.0, dp_log=-0.8, soft_log=(-1.5, -1.4)):
    from survival_em.sweep.claims import ModelRuns

    soft = _record(history=[
        _record(neg_free_energy=-2.0, expected_log_reward=-2.5, e_step_value=-2.2, log_survival=soft_log[0],
                kl_to_posterior=0.9),
        _record(neg_free_energy=-1.0, expected_log_reward=-1.2, e_step_value=-2.5, log_survival=soft_log[1],
                kl_to_posterior=0.3)])
    post = _record(history=[_record(log_survival=-2.0), _record(log_survival=-2.5)])
    return ModelRuns(_record(n_actions=3), 1, 0, _record(log_survival=uniform), _record(value=vi_value),
                     _record(log_survival=vi_log), _record(log_survival=dp_log), soft, post)


def test_claim_rows_by_hand():
    """The module docstring's definitions, worked out by hand for two made-up EM iterations."""
    from survival_em.verify.claims import CLAIMS

    rows = {r.claim: r for r in check_model_claims(_made_up_runs(), ("C4", "C5", "C7", "C8", "C9", "C10",
                                                                      "C11"))}
    want = {  # residual, value
        "C4": (0.2, 0.2),  # |−2 + 2.5| / 2.5 > |−1 + 1.2| / 1.2
        "C5": (0.2, 0.2),  # the chain −2.2, −2.0, −2.5, −1.0: (−2.0 + 2.5) / 2.5
        "C7": (2.0 - math.log(3), 0.7),  # gaps 2.0, 0.7 against T log A / k = log 3, log 3 / 2
        "C8": (0.5, 0.3),  # gaps 1.0, −0.2 against KL 0.9, 0.3
        "C10": (0.2, 1.7),  # L = −3, −2, −2.5: (−2 + 2.5) / 2.5; DP −0.8 − (−2.5)
        "C11": (0.0, 0.0),  # L = −3, −1.5, −1.4 never drops
    }
    for c, (res, val) in want.items():
        r = rows[c]
        assert r.residual == pytest.approx(res, rel=1e-12, abs=1e-15), c
        assert r.value == pytest.approx(val, rel=1e-12), c
        assert type(r.residual) is float and type(r.value) is float
        if c != "C11":
            assert r.verdict == ("pass" if res <= CLAIMS[c].tolerance else "fail"), c
    assert rows["C11"].verdict == "pass"
    # C9: low = (−0.5 + 1.0) / 1 violates max T·J_T ≤ log P(π_VI): fail, value = the gap 0.2
    assert rows["C9"] == ("C9", "fail", 0.5, pytest.approx(0.2, rel=1e-12), "")
    assert check_model_claims(_made_up_runs(vi_value=-1.5, vi_log=-1.0, dp_log=-0.8), ("C9",))[0][:3] == (
        "C9", "finding", 0.0)
    high = check_model_claims(_made_up_runs(vi_value=-4.0, vi_log=-2.0, dp_log=-4.0), ("C9",))[0]
    assert high[:3] == ("C9", "fail", 0.5)  # log P(π_VI) − max log P = 2, relative to 4
    assert check_model_claims(_made_up_runs(vi_value=-1.5, vi_log=-1.0, dp_log=-1.0), ("C9",))[0][:4] == (
        "C9", "pass", 0.0, 0.0)
    # C11 at its tolerance exactly: a pass; above it: a finding
    tol = CLAIMS["C11"].tolerance
    assert check_model_claims(_made_up_runs(uniform=0.0, soft_log=(-tol, -tol)), ("C11",))[0][:3] == (
        "C11", "pass", tol)
    assert check_model_claims(_made_up_runs(uniform=0.0, soft_log=(-2 * tol, 0.0)), ("C11",))[0][:3] == (
        "C11", "finding", 2 * tol)


def test_c1_c2_on_a_seeded_model():
    from survival_em.mdp.inference import evaluate, free_energy
    from survival_em.verify.claims import CLAIMS
    from survival_em.worlds.catalog import load_model_spec
    from survival_em.worlds.random_models import random_policy

    model = load_model_spec("random", {"seed": 5, "sizes": [3, 2]})
    runs = model_runs(model, 3, 2, 5, ("C1", "C2"))
    assert runs.seed == 5 and runs.soft is None and runs.posterior is None
    m = model.fully_observed()
    rng = np.random.default_rng(5)
    q, p = random_policy(rng, m, 3), random_policy(rng, m, 3)
    fe, log_p = free_energy(m, q, p, 3), evaluate(m, p, 3).log_survival
    c1, c2 = check_model_claims(runs, ("C2", "C1"))
    assert c1 == ("C1", "pass" if abs(log_p - fe.neg_free_energy - fe.kl_posterior) <= CLAIMS["C1"].tolerance
                  else "fail", abs(log_p - fe.neg_free_energy - fe.kl_posterior), fe.kl_posterior, "")
    assert c2 == ("C2", "pass", max(0.0, fe.neg_free_energy - log_p), log_p - fe.neg_free_energy, "")
    assert c1.value > 0  # two random policies: Q is not the posterior


# -- the engine's parts that need no cluster -------------------------------------------------

class _FakeClient:
    """What _check_memory and _wait_for_workers read of a distributed.Client."""

    def __init__(self, workers):
        self.workers, self.waited = workers, []

    def scheduler_info(self):
        return {"address": "tcp://s:1", "workers": self.workers}

    def wait_for_workers(self, n, timeout):
        self.waited.append((n, timeout))
        raise TimeoutError


def test_memory_of_the_workers_is_checked_against_the_tasks_need():
    gib = 2**30
    client = _FakeClient({"tcp://w:1": {"memory_limit": 3 * gib, "nthreads": 2},
                          "tcp://w:2": {"nthreads": 4}})
    spec = claims_sweep("random:0-0:3,2", 2, 3)
    engine._check_memory(spec._replace(task_memory=int(1.5 * gib)), client)  # 3 GiB for 2 × 1.5: enough
    engine._check_memory(spec._replace(task_memory=1), client)  # w:2 has no limit: never refused
    with pytest.raises(SweepError) as info:
        engine._check_memory(spec._replace(task_memory=int(1.5 * gib) + 1), client)
    assert str(info.value) == ("worker tcp://w:1 has memory_limit 3.00 GiB for 2 thread(s); a claims task "
                               "needs 1.50 GiB (grid_task_memory): start workers with --memory-limit, "
                               "or fewer threads / workers")
    assert engine._wait_for_workers(client) == 2 and client.waited == []
    empty = _FakeClient({})
    with pytest.raises(SweepError, match=r"^the cluster at tcp://s:1 has no worker \(\d+(\.\d+)? s waited\)"):
        engine._wait_for_workers(empty)
    assert empty.waited == [(1, engine.WORKER_WAIT_S)]


def test_format_csv_cells():
    rows = [{"a": 0.1, "b": None, "c": "x,y"}, {"a": 3, "c": 'say "hi"'}, {"a": True, "b": 1e-300}]
    assert format_csv(("a", "b", "c"), rows) == '0.1,,"x,y"\n3,,"say ""hi"""\nTrue,1e-300,\n'
    assert format_csv(("a",), []) == ""


def test_write_outputs_without_a_cluster(tmp_path):
    spec = grid_sweep({"recharge": [3, 5]}, horizon=3)
    done = {1: [{"point": "recharge=5", "recharge": 5, "verdict": "error", "message": "m"}],
            0: [{"point": "recharge=3", "recharge": 3, "verdict": "ok", "n_states": 9, "gap": 0.25}]}
    rows, s = engine._write_outputs(spec, tmp_path, spec.tasks, done, plot=True)
    assert rows == [done[0][0], done[1][0]]
    text = (tmp_path / "summary.json").read_text()
    assert text == json.dumps(s, indent=2, allow_nan=True) + "\n"
    want = {**summarize(spec, rows), "tasks_done": 2, "tasks_total": 2, "task_memory_bytes": spec.task_memory}
    assert json.dumps(s) == json.dumps(want)  # NaN bounds: compared as text
    assert (tmp_path / "figure.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["figure.png", "results.csv", "summary.json"]
    assert _lines(tmp_path / "results.csv")[0] == ",".join(spec.columns)
    (tmp_path / "figure.png").unlink()
    engine._write_outputs(spec, tmp_path, spec.tasks, done, plot=False)
    assert not (tmp_path / "figure.png").exists()


def _runs3(uniform=-1.5, post=(-1.4, -1.3), dp_log=-1.2, vi_value=-0.5, vi_log=-1.5):
    """Three made-up iterations, values of size in (1, 2): max(1, |·|) is |·| there."""
    from survival_em.sweep.claims import ModelRuns

    its = [(-1.5, -1.6, -1.55, -1.4, 0.1), (-1.2, -1.25, -1.6, -1.5, 0.4), (-1.1, -1.3, -1.15, -0.1, 0.2)]
    soft = _record(history=[_record(neg_free_energy=n, expected_log_reward=j, e_step_value=e, log_survival=s,
                                    kl_to_posterior=k) for n, j, e, s, k in its])
    posterior = _record(history=[_record(log_survival=x) for x in post])
    return ModelRuns(_record(n_actions=3), 1, 0, _record(log_survival=uniform), _record(value=vi_value),
                     _record(log_survival=vi_log), _record(log_survival=dp_log), soft, posterior)


def test_claim_rows_by_hand_three_iterations():
    from survival_em.sweep.claims import _asserted
    from survival_em.verify.claims import CLAIMS

    rows = {r.claim: r for r in check_model_claims(_runs3(), ("C4", "C5", "C7", "C8", "C9", "C10"))}
    want = {"C4": (0.2 / 1.3, 0.2 / 1.3),  # |−1.1 + 1.3| / 1.3
            "C5": (0.1 / 1.6, 0.1 / 1.6),  # the chain's drop −1.5 → −1.6
            "C7": (0.8 - math.log(3) / 3, 0.8),  # gaps 1.1, 0.75, 0.8 against log 3 / k
            "C8": (1.0 / 1.2, 0.2),  # gap 1.2 against KL 0.2, relative to 1.2
            "C9": (1.0 / 1.5, 0.3),  # low = (−0.5 + 1.5) / 1.5
            "C10": (0.0, 0.1)}  # L = −1.5, −1.4, −1.3 below DP −1.2, never dropping
    for c, (res, val) in want.items():
        assert rows[c].residual == pytest.approx(res, rel=1e-12, abs=0.0), c
        assert rows[c].value == pytest.approx(val, rel=1e-12), c
    above = check_model_claims(_runs3(post=(-1.4, -1.1)), ("C10",))[0]  # −1.1 above DP −1.2
    assert above.residual == pytest.approx(0.1 / 1.1, rel=1e-12)
    high = check_model_claims(_runs3(vi_value=-2.0, vi_log=-1.2, dp_log=-1.5), ("C9",))[0]
    assert high.residual == pytest.approx(0.3 / 1.5, rel=1e-12)
    tol = CLAIMS["C9"].tolerance  # ties at the tolerance: not a failure, not a finding
    tie = check_model_claims(_runs3(vi_value=-1.0, vi_log=tol, dp_log=0.0), ("C9",))[0]
    assert tie[:3] == ("C9", "pass", tol)
    assert check_model_claims(_runs3(vi_value=-1.0, vi_log=0.0, dp_log=tol), ("C9",))[0][:4] == (
        "C9", "pass", 0.0, tol)
    assert _asserted("C4", CLAIMS["C4"].tolerance, 1.0).verdict == "pass"


def test_model_runs_are_the_em_runs_asked_for():
    from survival_em.mdp.em import run_em
    from survival_em.sweep.claims import SUPPORTED_CLAIMS
    from survival_em.worlds.catalog import load_model_spec

    model = load_model_spec("random", {"seed": 2, "sizes": [3, 2]})
    runs = model_runs(model, 3, 2, 2, SUPPORTED_CLAIMS)
    m = model.fully_observed()
    for got, e_step in ((runs.soft, "soft"), (runs.posterior, "posterior")):
        want = run_em(m, 3, 2, progress=False, **({} if e_step == "soft" else {"e_step": "posterior"}))
        assert [r.log_survival for r in got.history] == [r.log_survival for r in want.history], e_step
    assert [r.log_survival for r in runs.soft.history] != [r.log_survival for r in runs.posterior.history]


# -- what run_sweep hands on, on its own LocalCluster and on a given client ------------------

def _counting_fsync(monkeypatch) -> list:
    """Count the journal's fsyncs: one per batch kept (a batch is one Dask task)."""
    calls = []
    real = engine.os.fsync

    def fsync(fd):
        calls.append(fd)
        real(fd)

    monkeypatch.setattr(engine.os, "fsync", fsync)
    return calls


def _check_handed_on(res, spec, d, seen, fsyncs, err, workers):
    """4 tasks in batches of 2, the bar on stderr, the figure, every key to on_result."""
    assert (res.computed, res.total, res.workers) == (4, 4, workers)
    assert len(fsyncs) == 2
    assert "4/4" in err and "task" in err
    assert (d / "figure.png").stat().st_size > 1000
    assert sorted(k for k, _ in seen) == sorted(t.key for t in spec.tasks)


def test_run_sweep_hands_every_option_to_its_own_cluster(tmp_path, monkeypatch, capsys):
    """client=None: connect(scheduler, workers) makes the cluster, and batch, progress, plot and
    on_result reach the run (a cluster of 1 worker process, not the default one per core)."""
    monkeypatch.delenv("DASK_SCHEDULER_ADDRESS", raising=False)
    spec = claims_sweep("random:0-3:3,2", 2, 2, "C9")
    fsyncs, seen = _counting_fsync(monkeypatch), []
    d = tmp_path / "d"
    res = run_sweep(spec, d, workers=1, batch=2, progress=True, plot=True, max_memory=2**30,
                    on_result=lambda key, rows: seen.append((key, rows)))
    _check_handed_on(res, spec, d, seen, fsyncs, capsys.readouterr().err, workers=1)


def test_run_sweep_hands_every_option_to_a_given_client(threads, tmp_path, monkeypatch, capsys):
    spec = claims_sweep("random:0-3:3,2", 2, 2, "C9")
    monkeypatch.setenv("DASK_SCHEDULER_ADDRESS", "nonsense://x")  # a client given: never read
    fsyncs, seen = _counting_fsync(monkeypatch), []
    d = tmp_path / "d"
    res = run_sweep(spec, d, client=threads, batch=2, progress=True, plot=True, max_memory=2**30,
                    on_result=lambda key, rows: seen.append((key, rows)))
    _check_handed_on(res, spec, d, seen, fsyncs, capsys.readouterr().err, workers=1)
    with pytest.raises(SweepError, match="results"):  # max_memory reaches the plan
        run_sweep(spec, tmp_path / "e", client=threads, max_memory=1)
    assert not (tmp_path / "e").exists()


@pytest.mark.parametrize(("option", "message"), [
    ({"scheduler": "http://x:1"}, r"^`--scheduler` is 'http://x:1': the scheme"),
    ({"workers": 0}, r"^`--workers` is 0"),
])
def test_run_sweep_checks_the_cluster_options_before_the_folder(option, message, tmp_path):
    """A bad --scheduler or --workers is named even when the folder is bad too: the plan checks
    them first (connect would only be reached after the folder's error)."""
    spec = claims_sweep("random:0-1:3,2", 2, 2, "C9")
    afile = tmp_path / "f"
    afile.write_text("x")
    with pytest.raises(SweepError, match=message):
        run_sweep(spec, afile, **option)
    assert afile.read_text() == "x"


# -- how _run cuts and schedules the batches (a made-up task; the client's submits seen) -------

class _SeenClient:
    """A client that notes each submit's key and batch, and how many were submitted when each
    batch's rows were kept (on_result); everything else is the real client's."""

    def __init__(self, client):
        self._client, self.keys, self.batches, self.submitted_at_result = client, [], [], []

    def __getattr__(self, name):
        return getattr(self._client, name)

    def submit(self, fn, kind, config, ts, *, key):
        self.keys.append(key)
        self.batches.append(ts)
        return self._client.submit(fn, kind, config, ts, key=key)

    def on_result(self, key, rows):
        self.submitted_at_result.append(len(self.keys))


def _made_up_batch(kind, config, ts):
    return [(key, error_rows(kind, config, params, "made up")) for key, params in ts]


def _seen_sweep(spec, out, cluster, monkeypatch, **kw) -> _SeenClient:
    monkeypatch.setattr(engine, "run_batch", _made_up_batch)
    seen = _SeenClient(cluster)
    run_sweep(spec, out, client=seen, progress=False, plot=False, on_result=seen.on_result, **kw)
    return seen


def _interrupted_after_the_first_batch(spec, out, client, **kw) -> None:
    """A made-up sweep stopped by an interrupt as its first batch's rows are kept."""
    def stop(key, rows):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_sweep(spec, out, client=client, progress=False, on_result=stop, **kw)


@pytest.fixture(scope="module")
def two_workers_three_threads():
    with _thread_cluster(2, 3) as c:
        yield c


@pytest.mark.parametrize(("n_models", "sizes"), [
    (4, [1] * 4),  # ceil(4 / 8) = 1
    (17, [3] * 5 + [2]),  # ceil(17 / 8) = 3
    (1000, [50] * 20),  # ceil(1000 / 8) = 125, at most 50
])
def test_claims_batches_default_to_an_eighth_per_worker_at_most_50(n_models, sizes, threads, tmp_path,
                                                                   monkeypatch):
    spec = claims_sweep(f"random:0-{n_models - 1}:3,2", 2, 2, "C9")
    seen = _seen_sweep(spec, tmp_path / "d", threads, monkeypatch)
    assert [len(b) for b in seen.batches] == sizes
    assert [k for b in seen.batches for k, _ in b] == [t.key for t in spec.tasks]


def test_claims_batches_count_the_workers_and_what_is_left(two_workers_three_threads, threads, tmp_path,
                                                           monkeypatch):
    spec = claims_sweep("random:0-16:3,2", 2, 2, "C9")
    seen = _seen_sweep(spec, tmp_path / "d", two_workers_three_threads, monkeypatch)
    assert [len(b) for b in seen.batches] == [2] * 8 + [1]  # ceil(17 / (8 · 2 workers)) = 2
    # resumed with 2 of 16 done: ceil(14 / 8) = 2 (not ceil(16 / 8) or ceil(18 / 8))
    spec = claims_sweep("random:0-15:3,2", 2, 2, "C9")
    _interrupted_after_the_first_batch(spec, tmp_path / "e", threads, plot=False)  # run_batch: made up
    seen = _seen_sweep(spec, tmp_path / "e", threads, monkeypatch, resume=True)
    assert [len(b) for b in seen.batches] == [2] * 7


@pytest.mark.parametrize("make", [lambda: sarsa_sweep("0-16", 3, params=SMALL_GRID),
                                  lambda: grid_sweep({"recharge": [3, 4, 5], "battery_max": [6, 7, 8]},
                                                     horizon=4)])
def test_other_kinds_run_one_task_a_batch(make, threads, tmp_path, monkeypatch):
    """One task a batch, also past 8 tasks a worker (where the claims' rule would batch)."""
    spec = make()
    assert len(spec.tasks) > 8
    seen = _seen_sweep(spec, tmp_path / "d", threads, monkeypatch)
    assert [len(b) for b in seen.batches] == [1] * len(spec.tasks)


def test_batches_in_flight_are_4_per_thread_at_least_8(two_workers_three_threads, threads, tmp_path,
                                                       monkeypatch):
    """Before the first batch's rows are kept, exactly in_flight batches were submitted (and one
    more right after): max(8, 4 · 1 thread) = 8, max(8, 4 · 6 threads) = 24."""
    from dask.base import tokenize

    spec = claims_sweep("random:0-39:3,2", 2, 2, "C9")
    seen = _seen_sweep(spec, tmp_path / "d", threads, monkeypatch, batch=1)
    assert seen.submitted_at_result[0] == 9
    assert seen.keys == [f"sweep-claims-{i}-{tokenize('claims', spec.config, b)}"
                         for i, b in enumerate(seen.batches)]
    seen = _seen_sweep(spec, tmp_path / "e", two_workers_three_threads, monkeypatch, batch=1)
    assert seen.submitted_at_result[0] == 25


@pytest.mark.parametrize(("progress", "terminal", "shown"), [
    (True, False, True), (False, True, False), (None, True, True), (None, False, False)])
def test_the_bar_counts_tasks_from_those_done_before(progress, terminal, shown, threads, tmp_path,
                                                     monkeypatch, capsys):
    """progress: shown when True, or None on a terminal; the bar starts at the tasks a resume
    skips and counts to the total, in tasks."""
    spec = claims_sweep("random:0-3:3,2", 2, 2, "C9")
    monkeypatch.setattr(engine, "run_batch", _made_up_batch)
    _interrupted_after_the_first_batch(spec, tmp_path / "d", threads, plot=False, batch=1)
    assert capsys.readouterr().err == ""
    monkeypatch.setattr(sys.stderr, "isatty", lambda: terminal)
    res = run_sweep(spec, tmp_path / "d", client=threads, progress=progress, plot=False, resume=True)
    err = capsys.readouterr().err
    assert (res.skipped, res.computed) == (1, 3)
    if shown:
        assert re.search(r"\b4/4 \[", err) and "task/s" in err and "0/4" not in err
    else:
        assert err == ""


def test_a_batch_must_give_one_result_per_task_and_the_seconds_are_the_runs(threads, tmp_path, monkeypatch):
    import time

    spec = claims_sweep("random:0-3:3,2", 2, 2, "C9")
    monkeypatch.setattr(engine, "run_batch", _made_up_batch)
    t0 = time.perf_counter()
    res = run_sweep(spec, tmp_path / "d", client=threads, progress=False, plot=False, batch=2)
    assert 0 < res.seconds <= time.perf_counter() - t0
    monkeypatch.setattr(engine, "run_batch", lambda kind, config, ts: _made_up_batch(kind, config, ts)[:-1])
    with pytest.raises(ValueError, match="zip"):  # a task left without rows is never passed over
        run_sweep(spec, tmp_path / "e", client=threads, progress=False, plot=False, batch=2)


# -- the grid's stated memory, its traced peak, and the figures' edge cases ------------------

def test_grid_task_memory_covers_the_two_policies_and_the_default_grid():
    """A grid task keeps the two optima's time-varying (T, S) int64 policies (16·T bytes a
    state) and the model (more than 1 kB a state): the stated need must cover both, at every
    horizon; a grid with no battery_max is the default paper grid, 196,344 states (its spec)."""
    for n_states in (1_000, 196_344):
        for horizon in (1, 100, 10_000):
            need = grid_task_memory(n_states, horizon)
            assert need >= n_states * (16 * horizon + 1024)
            assert need - grid_task_memory(0, horizon) == n_states * (grid_task_memory(1, horizon)
                                                                      - grid_task_memory(0, horizon))
    assert grid_sweep({"recharge": [3]}, horizon=4).task_memory == grid_task_memory(196_344, 4)


def test_grid_task_row_reports_the_traced_peak_in_mib(monkeypatch):
    monkeypatch.setattr(tasks.tracemalloc, "get_traced_memory", lambda: (0, 5 * 2**20))
    spec = grid_sweep({k: [v] for k, v in SMALL_GRID.items()}, horizon=6, max_count=5)
    ((_, (row,)),) = run_batch(spec.kind, spec.config, spec.tasks)
    assert row["peak_traced_mb"] == 5.0


def test_grid_figure_labels_by_a_parameter_of_two_values_and_names_each_fixed_one(monkeypatch, tmp_path):
    saved = _Saved(monkeypatch)
    spec = grid_sweep({"recharge": [3, 5], "battery_max": [6], "optimum": [3.0]}, horizon=4)
    rows = [{"point": f"p{r}", "recharge": r, "battery_max": 6, "optimum": 3.0, "verdict": "ok",
             "uniform_median_lifetime": 1.0, "gap": 0.5, "battery_at_death_dp": 2.0} for r in (3, 5)]
    write_figure(spec, rows, tmp_path / "f.png")
    fig = saved.calls[-1][0]
    assert [t.get_text() for t in fig.axes[0].get_yticklabels()] == ["recharge=3", "recharge=5"]
    assert fig._suptitle.get_text() == "paper_grid(battery_max=6, optimum=3.0), T = 4"


def test_sarsa_figure_of_one_seed_draws_its_optimum(monkeypatch, tmp_path):
    saved = _Saved(monkeypatch)
    spec = sarsa_sweep("0-0", 2, eval_every=2, params=SMALL_GRID)
    rows = [{"seed": 0, "episodes": 2, "verdict": "ok", "median_lifetime": 5.0, "log_survival": -1.0,
             "optimum_median_lifetime": 7.0}]
    write_figure(spec, rows, tmp_path / "f.png")
    _, opt = saved.calls[-1][0].axes[0].get_lines()
    assert opt.get_ydata()[0] == 7.0


def test_a_failed_claims_batch_gives_an_error_row_per_claim(threads, tmp_path, monkeypatch):
    def broken(kind, config, ts):
        raise RuntimeError("boom")

    monkeypatch.setattr(engine, "run_batch", broken)
    spec = claims_sweep("random:0-1:3,2", 2, 2, "C9,C11")
    res = run_sweep(spec, tmp_path / "d", client=threads, progress=False, plot=False)
    assert [(r["model"], r["claim"], r["verdict"], r["message"]) for r in res.rows] == [
        (f"random:{m}:3,2", c, "error", "RuntimeError: boom") for m in (0, 1) for c in ("C9", "C11")]


def test_the_figure_only_when_asked_and_the_sweep_finished(threads, tmp_path, monkeypatch):
    spec = claims_sweep("random:0-3:3,2", 2, 2, "C9")
    monkeypatch.setattr(engine, "run_batch", _made_up_batch)
    run_sweep(spec, tmp_path / "d", client=threads, progress=False, plot=False, batch=1)
    assert not (tmp_path / "d" / "figure.png").exists()
    _interrupted_after_the_first_batch(spec, tmp_path / "e", threads, plot=True, batch=1)
    assert (tmp_path / "e" / "summary.json").exists() and not (tmp_path / "e" / "figure.png").exists()
    run_sweep(spec, tmp_path / "e", client=threads, progress=False, plot=True, resume=True)
    assert (tmp_path / "e" / "figure.png").stat().st_size > 1000
