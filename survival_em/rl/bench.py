"""``python -m survival_em.rl.bench sarsa``: the paper's Sarsa(λ) experiment, simulated and exact.

    python -m survival_em.rl.bench sarsa --episodes N --seed S --out DIR
        [--eval-every 1000] [--eval-episodes 1000] [--exact-horizon T] [--exact-every K]
        [--trace replacing|accumulating] [--max-episode-steps M] [--grid KEY=VALUE,...] [--quiet]

Writes ``DIR/sarsa.csv`` (one row per checkpoint: the simulated statistics of the frozen agent
and the exact values of the same quantities), ``DIR/sarsa.json`` (the same rows, the uniform
random agent, the exact optima, the settings and the versions) and the figures
``DIR/sarsa_lifetime.png`` (the paper's Figure 4) and ``DIR/sarsa_battery.png`` (Figure 5),
every file written atomically; ``sarsa.csv`` is rewritten after every checkpoint, so an
interrupted run keeps the rows it finished. Progress: a tqdm bar on a terminal, else a line
on stderr every 10 s (``--quiet``: none). Exit status 0 on success, 2 on bad usage or bad
input: ``--out`` must be a folder that can be made and written, and the exact scoring's memory
estimate must fit ``--max-memory`` (default: the memory available), both checked before
training starts.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import platform
import sys
import time
from pathlib import Path

import numpy as np

from survival_em import __version__
from survival_em.core.atomic import output_problem, write_atomic
from survival_em.core.display import legend_below
from survival_em.core.errors import HorizonError, ModelError, PolicyError
from survival_em.core.resources import check_memory, estimate_run_memory
from survival_em.rl.experiment import ExperimentResult, run_experiment
from survival_em.rl.sarsa import DEFAULT_EXACT_HORIZON, SarsaConfig
from survival_em.worlds.cli_args import MAX_MEMORY_HELP, int_arg, max_memory_arg

__all__ = ["main", "result_rows", "summary_lines", "CSV_COLUMNS"]

#: The columns of ``sarsa.csv``: ``sim_*`` from the test episodes, ``exact_*`` exact (empty
#: where the checkpoint was not scored).
CSV_COLUMNS = (
    "episodes", "train_steps", "visited_observations",
    "sim_median_lifetime", "sim_mean_lifetime", "sim_battery_mean", "sim_battery_std",
    "sim_median_a", "sim_median_b", "sim_mean_a", "sim_mean_b", "sim_truncated",
    "exact_median_lifetime", "exact_mean_lifetime", "exact_log_survival", "exact_alive_probability",
    "exact_expected_log_reward", "exact_discounted_value", "exact_battery_mean",
    "exact_battery_std", "exact_median_a", "exact_median_b", "exact_mean_a", "exact_mean_b",
    "exact_regret_log_survival", "exact_regret_expected_log_reward", "exact_max_count",
)
_SIM_FIELDS = ("median_lifetime", "mean_lifetime", "battery_mean", "battery_std", "median_a",
               "median_b", "mean_a", "mean_b")
_EXACT_FIELDS = ("median_lifetime", "mean_lifetime", "log_survival", "alive_probability",
                 "expected_log_reward", "discounted_value", "battery_mean", "battery_std", "median_a",
                 "median_b", "mean_a", "mean_b", "regret_log_survival", "regret_expected_log_reward",
                 "max_count")
#: "Battery at death near the optimum" means within this many units of ``optimum``.
BATTERY_NEAR = 5.0
#: The paper: the random agent "cannot stay alive longer than 25 time steps".
RANDOM_LIMIT = 25


# -- the table ------------------------------------------------------------------------------------
def _num(x):
    """JSON-safe: NaN and None become None, numpy scalars Python numbers."""
    if x is None:
        return None
    if isinstance(x, bool | np.bool_):
        return bool(x)
    if isinstance(x, int | np.integer):
        return int(x)
    x = float(x)
    return None if math.isnan(x) else x


def checkpoint_row(c) -> dict:
    """The CSV row (keys :data:`CSV_COLUMNS`, None where not available) of one checkpoint."""
    row = {"episodes": c.episodes, "train_steps": c.train_steps,
           "visited_observations": c.visited_observations}
    row.update({f"sim_{k}": _num(getattr(c.simulated, k)) for k in _SIM_FIELDS})
    row["sim_truncated"] = c.simulated.n_truncated
    row.update({f"exact_{k}": None if c.exact is None else _num(getattr(c.exact, k))
                for k in _EXACT_FIELDS})
    return row


def result_rows(result: ExperimentResult) -> list[dict]:
    """One dict per checkpoint with the keys :data:`CSV_COLUMNS` (None where not available)."""
    return [checkpoint_row(c) for c in result.checkpoints]


def _stats_dict(stats) -> dict:
    return {k: _num(v) for k, v in stats._asdict().items()}


def _versions() -> dict:
    import scipy

    out = {"survival_em": __version__, "numpy": np.__version__, "scipy": scipy.__version__,
           "python": platform.python_version()}
    for name in ("matplotlib", "tqdm"):
        try:
            out[name] = __import__(name).__version__
        except ImportError:  # pragma: no cover
            out[name] = None
    return out


def _report(result: ExperimentResult, model, argv: list[str]) -> dict:
    cfg = result.config._asdict()
    return {
        "experiment": "sarsa",
        "command": ["python", "-m", "survival_em.rl.bench", *argv],
        "model": {"name": model.metadata.get("name"), "params": model.metadata.get("params"),
                  "n_states": model.n_states, "n_observations": model.n_observations,
                  "n_actions": model.n_actions},
        "config": cfg,
        "seed": result.seed,
        "episodes": int(result.train_lifetimes.size),
        "eval_every": result.eval_every,
        "eval_episodes": result.eval_episodes,
        "exact_horizon": result.exact_horizon,
        "exact_every": result.exact_every,
        "columns": list(CSV_COLUMNS),
        "rows": result_rows(result),
        "random": {"simulated": _stats_dict(result.random.simulated),
                   "exact": _stats_dict(result.random.exact)},
        "optimum": _stats_dict(result.optimum),
        "summary": summary_lines(result, model),
        "timings_s": {k: round(float(v), 3) for k, v in result.timings.items()},
        "versions": _versions(),
    }


def _csv_text(rows: list[dict]) -> str:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(CSV_COLUMNS), lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: "" if row[k] is None else row[k] for k in CSV_COLUMNS})
    return buf.getvalue()


# -- atomic writes ------------------------------------------------------------------------------
def _write_atomic(path: Path, write) -> Path:
    """``write(tmp_path)`` then rename over ``path`` (same directory), or remove the temp file."""
    return write_atomic(path, write)


def _write_text(path: Path, text: str) -> Path:
    def write(tmp):
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write(text)

    return _write_atomic(path, write)


# -- figures --------------------------------------------------------------------------------------
def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save_figure(fig, path: Path) -> Path:
    def write(tmp):
        fig.savefig(tmp, dpi=120, bbox_inches="tight", format="png")

    return _write_atomic(path, write)


def _series(result: ExperimentResult, field: str, exact: bool):
    xs, ys = [], []
    for c in result.checkpoints:
        stats = c.exact if exact else c.simulated
        if stats is None:
            continue
        v = getattr(stats, field)
        xs.append(c.episodes)
        ys.append(np.nan if v is None else float(v))
    return np.array(xs), np.array(ys)


def _baseline(ax, value, label, style, color, pale: bool = False):
    """A horizontal line; ``pale``: wide and translucent, drawn under a line it may equal."""
    if value is not None and not (isinstance(value, float) and math.isnan(value)):
        kw = {"linewidth": 6, "alpha": 0.3, "linestyle": "-"} if pale else {
            "linewidth": 1.2, "linestyle": style}
        ax.axhline(float(value), color=color, label=label, **kw)


def _integer_axes(ax, y: bool = True, nbins: int | str = "auto") -> None:
    from matplotlib.ticker import MaxNLocator

    ax.xaxis.set_major_locator(MaxNLocator(nbins=nbins, integer=True))
    if y:
        ax.yaxis.set_major_locator(MaxNLocator(integer=True))


def _legend_below(fig, axes, ncol: int = 3) -> None:
    legend_below(fig, axes, ncol)


def plot_lifetime(result: ExperimentResult, path) -> Path:
    """Figure 4: the median survival time of the frozen agent against the training episodes.

    Learned agent solid (simulated), its exact medians as markers on a dotted line (a median
    beyond the horizon T, S(T) > 1/2, as a triangle at T); the random agent dashed (simulated)
    over a wide pale band (exact), so the two stay visible where they agree; the survival-DP
    optimum's exact median dash-dotted (at T, labelled "> T", when it lies beyond the horizon).
    Integer ticks; the legend sits under the axes."""
    plt = _pyplot()
    T = result.exact_horizon
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    _baseline(ax, result.random.exact.median_lifetime, "random, exact", ":", "C1", pale=True)
    _baseline(ax, result.random.simulated.median_lifetime, "random, simulated", "--", "C1")
    x, y = _series(result, "median_lifetime", exact=False)
    ax.plot(x, y, "-", color="C0", label="Sarsa(λ), simulated")
    xe, ye = _series(result, "median_lifetime", exact=True)
    ax.plot(xe, ye, "o:", color="C0", markersize=5, mfc="none",
            label=f"Sarsa(λ), exact (T = {T})")
    beyond = np.isnan(ye)
    if beyond.any():
        ax.plot(xe[beyond], np.full(beyond.sum(), T), "^", color="C0", markersize=6,
                label=f"Sarsa(λ), exact median > T = {T}")
    opt = result.optimum.median_lifetime
    _baseline(ax, T if opt is None else opt,
              f"survival-DP optimum, exact: {'> T' if opt is None else opt}", "-.", "k")
    ax.set_xlabel("training episodes")
    ax.set_ylabel("median survival time (steps)")
    ax.set_ylim(bottom=0)
    ax.set_title(f"Median lifetime of the frozen agent ({result.eval_episodes} test episodes)")
    _integer_axes(ax)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    _legend_below(fig, [ax])
    try:
        return _save_figure(fig, Path(path))
    finally:
        plt.close(fig)


def plot_battery(result: ExperimentResult, path, optimum_battery: float | None = None) -> Path:
    """Figure 5: top, the battery at death (mean ± std, the band clipped at 0, where the battery
    ends); bottom left, the median number of A eaten; bottom right, of B (counts: from 0,
    integer ticks). Learned solid (simulated) and open markers (exact); random dashed
    (simulated) over a wide pale line (exact). Every panel has its axis labels; one legend
    under the figure."""
    plt = _pyplot()
    fig = plt.figure(figsize=(7.2, 6.4))
    grid = fig.add_gridspec(2, 2)
    top = fig.add_subplot(grid[0, :])
    rs, re = result.random.simulated, result.random.exact
    _baseline(top, re.battery_mean, "random, exact", ":", "C1", pale=True)
    _baseline(top, rs.battery_mean, "random, simulated", "--", "C1")
    x, m = _series(result, "battery_mean", exact=False)
    _, s = _series(result, "battery_std", exact=False)
    top.plot(x, m, "-", color="C0", label="Sarsa(λ), simulated (mean)")
    top.fill_between(x, np.maximum(m - s, 0), m + s, color="C0", alpha=0.15,
                     label="Sarsa(λ), simulated ± std")
    xe, me = _series(result, "battery_mean", exact=True)
    _, se = _series(result, "battery_std", exact=True)
    lower = np.minimum(se, me)            # the bar stops at 0: a battery is never negative
    top.errorbar(xe, me, yerr=(lower, se), fmt="o", color="C0", mfc="none", markersize=5,
                 capsize=2, label="Sarsa(λ), exact (mean ± std)")
    if optimum_battery is not None:
        _baseline(top, optimum_battery, f"optimum of f: E = {optimum_battery:g}", "-.", "k")
    top.set_ylabel("battery at death")
    top.set_xlabel("training episodes")
    top.set_ylim(bottom=0)
    _integer_axes(top, y=False)
    top.grid(alpha=0.3)
    axes = [top]
    for col, (field, name) in enumerate((("median_a", "A (food)"), ("median_b", "B (poison)"))):
        ax = fig.add_subplot(grid[1, col])
        _baseline(ax, getattr(re, field), "random, exact", ":", "C1", pale=True)
        _baseline(ax, getattr(rs, field), "random, simulated", "--", "C1")
        x, y = _series(result, field, exact=False)
        ax.plot(x, y, "-", color="C0", label="Sarsa(λ), simulated")
        xe, ye = _series(result, field, exact=True)
        ax.plot(xe, ye, "o:", color="C0", mfc="none", markersize=5, label="Sarsa(λ), exact")
        ax.set_title(f"median number of {name} eaten", fontsize=9)
        ax.set_xlabel("training episodes")
        ax.set_ylabel(f"median count of {name.split()[0]}")
        top_y = max(1.0, *(v for v in np.r_[y, ye] if np.isfinite(v)))
        ax.set_ylim(0, top_y * 1.1 + 0.1)
        _integer_axes(ax, nbins=4)
        ax.grid(alpha=0.3)
        axes.append(ax)
    fig.tight_layout()
    _legend_below(fig, axes)
    try:
        return _save_figure(fig, Path(path))
    finally:
        plt.close(fig)


# -- the summary ---------------------------------------------------------------------------------
def _fmt(x, digits: int = 2) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "n/a"
    if isinstance(x, int | np.integer):
        return str(int(x))
    return f"{float(x):.{digits}f}"


def _median_text(m, horizon: int) -> str:
    return f"> {horizon} (S(T) > 1/2)" if m is None else str(m)


def summary_lines(result: ExperimentResult, model=None) -> list[str]:
    """The paper's statements, each against the numbers of this run."""
    T = result.exact_horizon
    rnd, opt = result.random, result.optimum
    first, last = result.checkpoints[0], result.checkpoints[-1]
    scored = [c for c in result.checkpoints if c.exact is not None]
    last_exact = scored[-1] if scored else None
    lines = []
    m = rnd.exact.median_lifetime
    lines.append(
        f"random agent: exact median lifetime {_median_text(m, T)}, simulated "
        f"{_fmt(rnd.simulated.median_lifetime, 1)}; the paper's 'cannot stay alive longer than "
        f"{RANDOM_LIMIT} steps' (as a median): {'holds' if m is not None and m <= RANDOM_LIMIT else 'fails'}")
    grew_sim = last.simulated.median_lifetime > first.simulated.median_lifetime
    text = (f"learned median lifetime, simulated: {_fmt(first.simulated.median_lifetime, 1)} at "
            f"{first.episodes} episodes -> {_fmt(last.simulated.median_lifetime, 1)} at "
            f"{last.episodes}")
    if len(scored) >= 2:
        a, b = scored[0].exact.median_lifetime, scored[-1].exact.median_lifetime
        text += (f"; exact: {_median_text(a, T)} -> {_median_text(b, T)}")
    best = max(result.checkpoints, key=lambda c: c.simulated.median_lifetime)
    lines.append(text + f"; grows: {'yes' if grew_sim else 'no'} (largest simulated median "
                 f"{_fmt(best.simulated.median_lifetime, 1)} at {best.episodes} episodes)")
    if last_exact is not None:
        ex = last_exact.exact
        bs = [c.exact.median_b for c in scored]
        lines.append(
            f"B eaten at {last_exact.episodes} episodes: exact median {_fmt(ex.median_b, 1)}, "
            f"exact mean {_fmt(ex.mean_b, 3)}, simulated median {_fmt(last_exact.simulated.median_b, 1)}"
            f" / mean {_fmt(last_exact.simulated.mean_b, 3)}; median 0 at every checkpoint: exact "
            f"{'yes' if all(b == 0 for b in bs) else 'no'}, simulated "
            f"{'yes' if all(c.simulated.median_b == 0 for c in result.checkpoints) else 'no'} "
            f"(the paper: always zero)")
        target = None if model is None else (model.metadata.get("params") or {}).get("optimum")
        near = (target is not None and ex.battery_mean is not None
                and abs(ex.battery_mean - float(target)) <= BATTERY_NEAR)
        lines.append(
            f"battery at death at {last_exact.episodes} episodes: exact (given L < T) "
            f"{_fmt(ex.battery_mean)} ± "
            f"{_fmt(ex.battery_std)}, simulated {_fmt(last_exact.simulated.battery_mean)} ± "
            f"{_fmt(last_exact.simulated.battery_std)}; random agent exact {_fmt(rnd.exact.battery_mean)}"
            f" ± {_fmt(rnd.exact.battery_std)}"
            + ("" if target is None else
               f"; within {BATTERY_NEAR:g} of {target}: {'yes' if near else 'no'}"))
        lines.append(
            f"learned agent (exact, T = {T}): log P(Ā_T) {_fmt(ex.log_survival, 4)} vs the "
            f"survival-DP optimum {_fmt(opt.log_survival, 4)} (regret {_fmt(ex.regret_log_survival, 4)} "
            f"nats; VI policy {_fmt(opt.vi_log_survival, 4)}); median lifetime "
            f"{_median_text(ex.median_lifetime, T)} vs {_median_text(opt.median_lifetime, T)} "
            f"(survival DP), {_median_text(opt.vi_median_lifetime, T)} (VI); random "
            f"{_fmt(rnd.exact.log_survival, 4)}")
    return lines


# -- the command line ---------------------------------------------------------------------------
def _grid_params(text: str) -> dict:
    """``KEY=VALUE,...`` keywords of ``paper_grid`` (ints where they parse, else floats)."""
    out = {}
    for part in filter(None, (p.strip() for p in text.split(","))):
        key, sep, value = part.partition("=")
        if not sep or not key.strip():
            raise argparse.ArgumentTypeError(f"`--grid` {text!r}: expected KEY=VALUE,...")
        try:
            out[key.strip()] = int(value)
        except ValueError:
            try:
                out[key.strip()] = float(value)
            except ValueError:
                raise argparse.ArgumentTypeError(
                    f"`--grid` {text!r}: {value!r} is not a number") from None
    return out


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m survival_em.rl.bench",
        description="Benchmarks of RL agents against the exact ground truth.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    p = sub.add_parser("sarsa", help="the paper's Sarsa(λ) experiment on the paper grid",
                       description="Train tabular Sarsa(λ) on the paper grid; every EVAL_EVERY "
                       "episodes freeze it, test it on EVAL_EPISODES episodes and score it exactly.")
    p.add_argument("--episodes", type=int_arg("--episodes"), required=True, help="training episodes")
    p.add_argument("--seed", type=int_arg("--seed", 0), required=True, help="the run's seed")
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--eval-every", type=int_arg("--eval-every"), default=1000,
                   help="episodes between checkpoints")
    p.add_argument("--eval-episodes", type=int_arg("--eval-episodes"), default=1000,
                   help="test episodes per checkpoint")
    p.add_argument("--exact-horizon", type=int_arg("--exact-horizon"), default=DEFAULT_EXACT_HORIZON,
                   help=f"horizon T of the exact scoring (default {DEFAULT_EXACT_HORIZON})")
    p.add_argument("--exact-every", type=int_arg("--exact-every"), default=1,
                   help="score every K-th checkpoint exactly (the first and last always)")
    p.add_argument("--trace", choices=("replacing", "accumulating"), default="replacing")
    p.add_argument("--max-episode-steps", type=int_arg("--max-episode-steps"),
                   default=SarsaConfig().max_episode_steps)
    p.add_argument("--grid", type=_grid_params, default={},
                   help="paper_grid keywords, e.g. width=2,height=2,battery_max=20")
    p.add_argument("--max-memory", type=max_memory_arg, metavar="SIZE", help=MAX_MEMORY_HELP)
    p.add_argument("--quiet", action="store_true", help="no progress bar, print only the summary")
    return parser


def _run_sarsa(args, argv: list[str]) -> int:
    from survival_em.worlds.grid import paper_grid

    problem = output_problem(args.out, folder=True)
    if problem:
        print(f"python -m survival_em.rl.bench: error: `--out` {problem}", file=sys.stderr)
        return 2
    try:
        model = paper_grid(**args.grid)
    except (TypeError, ModelError) as exc:
        print(f"python -m survival_em.rl.bench: error: `--grid`: {exc}", file=sys.stderr)
        return 2
    estimate = estimate_run_memory(model.n_states, model.n_actions, args.exact_horizon,
                                   model.transition_matrix.nnz, model.observations.nnz)
    try:
        check_memory(estimate, args.max_memory, f"`--exact-horizon` {args.exact_horizon} on {model!r}")
    except HorizonError as exc:
        print(f"python -m survival_em.rl.bench: error: {exc}", file=sys.stderr)
        return 2
    config = SarsaConfig(trace=args.trace, max_episode_steps=args.max_episode_steps)
    started = time.perf_counter()
    rows_so_far: list[dict] = []

    def keep(checkpoint) -> None:  # sarsa.csv as it goes: an interrupted run keeps its rows
        rows_so_far.append(checkpoint_row(checkpoint))
        _write_text(args.out / "sarsa.csv", _csv_text(rows_so_far))

    try:
        result = run_experiment(
            model, args.episodes, args.seed, eval_every=args.eval_every,
            eval_episodes=args.eval_episodes, config=config, exact_horizon=args.exact_horizon,
            exact_every=args.exact_every, progress=False if args.quiet else None,
            on_checkpoint=keep)
    except PolicyError as exc:
        print(f"python -m survival_em.rl.bench: error: {exc}", file=sys.stderr)
        return 2
    out = args.out
    report = _report(result, model, argv)
    optimum = (model.metadata.get("params") or {}).get("optimum")
    try:  # the CSV and JSON first: a figure that fails to write loses no numbers
        _write_text(out / "sarsa.csv", _csv_text(report["rows"]))
        _write_text(out / "sarsa.json", json.dumps(report, indent=2, allow_nan=False) + "\n")
        plot_lifetime(result, out / "sarsa_lifetime.png")
        plot_battery(result, out / "sarsa_battery.png", optimum)
    except OSError as exc:
        print(f"python -m survival_em.rl.bench: error: `--out` {str(out)!r}: "
              f"{type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    if not args.quiet:
        print(_table_text(report["rows"]))
        print()
    for line in report["summary"]:
        print(line)
    print(f"wrote {out / 'sarsa.csv'}, sarsa.json, sarsa_lifetime.png, sarsa_battery.png "
          f"in {time.perf_counter() - started:.1f} s")
    return 0


def _table_text(rows: list[dict]) -> str:
    cols = ("episodes", "sim_median_lifetime", "exact_median_lifetime", "exact_log_survival",
            "sim_battery_mean", "sim_battery_std", "exact_battery_mean", "exact_battery_std",
            "sim_median_a", "exact_median_a", "sim_median_b", "exact_median_b")
    heads = ("episodes", "sim med L", "exact med L", "exact logP", "sim E mean", "sim E std",
             "exact E mean", "exact E std", "sim med A", "exact med A", "sim med B", "exact med B")
    body = [[_fmt(r[c], 4 if c == "exact_log_survival" else 1) if r[c] is not None else "-"
             for c in cols] for r in rows]
    widths = [max(len(h), *(len(b[i]) for b in body)) for i, h in enumerate(heads)]
    lines = ["  ".join(h.rjust(w) for h, w in zip(heads, widths, strict=True))]
    lines += ["  ".join(v.rjust(w) for v, w in zip(b, widths, strict=True)) for b in body]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit status (2 on bad usage)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        args = _parser().parse_args(argv)
    except SystemExit as exc:  # argparse exits 2 on bad usage, 0 on --help
        return int(exc.code or 0)
    if args.command == "sarsa":
        return _run_sarsa(args, argv)
    return 2  # pragma: no cover - argparse rejects unknown commands


if __name__ == "__main__":
    from survival_em.core.resources import huge_pages_off

    huge_pages_off()
    sys.exit(main())
