"""Alpha-vector planning against the belief enumeration, per file, objective and horizon.

Run from the repository root::

    python benchmarks/bench_alpha.py [--timeout 120] [--models tiger.95,4x3.95] [--out table.md]

For each model and horizon T, both objectives (max T·J_T: ``expected_log_reward``; max
log P(Ā_T): ``log_survival``) by five routes, each in its own process, stopped after
``--timeout`` seconds (a stopped route is not tried at larger T):

* enumerate: ``belief_value_iteration`` / ``belief_survival_dp`` with ``method="enumerate"``
  (the reachable belief tree; nodes = its size over all depths);
* alpha: ``alpha_value_iteration`` / ``alpha_survival_dp`` with ``tree_depth=1``: vectors at
  every depth, the roots alone on the tree (vectors = the most on one depth, all faces; LPs =
  linear programmes solved);
* alpha own states: the same with ``form="model"`` (the model's own states: for a Cassandra
  file its (state, last observation) pairs, hallway's 896 instead of 57, still one vector set
  per observation's face);
* alpha flat: ``form="flat"``, the model's own states on one face (every vector of length S:
  a planner without lumping and faces);
* tree+alpha: ``tree_depth="auto"``: the first k depths on the belief tree (at most 20 000
  nodes), vectors below (the default of the alpha planners and of ``method="alpha"``).

``--bounds`` prints instead the certified bounds of ``pomdp_bounds`` (survival_em.pomdp.bounds)
at ``--bounds-horizon`` (default 50) on ``--models`` (default hallway, 4x3.95) for each
``--n-beliefs`` (default 64,256): lower (the exact value of the point-based plan), upper (the
sawtooth, or the fast informed bound where lower; the latter alone in its own column), gap,
the gap relative to |lower| (T·J_T) and whether the issue's goal
holds (gap ≤ 1 % of the value for T·J_T, ≤ 0.01 nats for log P, within 300 s); each call in its
own process under ``--timeout``. With ``--budget SECONDS`` each call runs the anytime search
(``pomdp_bounds(..., n_beliefs=N, time_budget=SECONDS)``: the backups at the N sampled beliefs
per depth, then trials until the budget, counted from the call's start; the table adds the
budget and the trials run).

``--pomdp-py`` compares with pomdp-py (PyPI ``pomdp-py``, if installed): its exact belief-tree
value ``pomdp_py.algorithms.value_function.value`` on tiger.95's own arrays (states, actions,
observations, T, O and R = log p read from the loaded model, so both sides solve the same
model), undiscounted, at the root belief, for H = 1 … ``--pomdp-py-horizons``, against
``alpha_value_iteration``; values in the file's units (value + H·reward_offset).

``--paper-grid`` brackets the history-dependent optima of the default paper grid at
``--bounds-horizon``: it checks the point-mass lemma of proofs/Q6 on every state (each
observation row one-hot; each o₀ of positive probability from one state; each (s, a, o') at
most one s'), under which max over history-dependent policies = the fully observed optimum
(VI, survival DP), so lower = upper there; with ``--memoryless-budget SECONDS`` it also runs
``optimise_memoryless`` (mirror ascent, gtol 1e-10) for the best memoryless value below.

seconds: wall time (time.perf_counter) of one call, model loading excluded; "timeout" past
``--timeout``; "too large" when the tree or a vector set exceeds its limit. The value column
is the first route's optimum (the routes agree to 1e-10: tests/pomdp/test_alpha.py). A
Cassandra file's value in its own units is value + T·``metadata["reward_offset"]``. Public API
only (survival_em.load, survival_em.pomdp.alpha, survival_em.pomdp.belief_planning,
survival_em.pomdp.bounds).
"""

from __future__ import annotations

import argparse
import datetime
import multiprocessing as mp
import os
import platform
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
try:
    import survival_em  # noqa: F401
except ImportError:  # running from a checkout that is not installed
    sys.path.insert(0, str(ROOT))

DATA = ROOT / "tests" / "data"
MODELS = {
    "tiger.95": (3, 10, 30, 100),
    "1d.noisy": (5, 10, 20),
    "parr95.95": (5, 10, 20),
    "4x3.95": (4, 6, 9, 12, 15),
    "mini-hall2": (4, 8, 12),
    "hallway": (2, 3, 4, 5),
    "tiger_pomdp": (8, 30, 100),
    "random S5 A2 O3": (3, 5, 7),
}
ROUTES = ("enumerate", "alpha", "alpha own states", "alpha flat", "tree+alpha")


def _model(name: str):
    import survival_em as se
    from survival_em.worlds.pomdps import tiger_pomdp
    from survival_em.worlds.random_models import random_model

    if name == "tiger_pomdp":
        return tiger_pomdp()
    if name == "random S5 A2 O3":  # random_model(0, 5, 2, 3)
        return random_model(0, 5, 2, 3)
    return se.load(DATA / f"{name}.POMDP", **({"renormalize": True} if name == "1d.noisy" else {}))


def _run(name: str, route: str, objective: str, horizon: int, conn) -> None:
    from survival_em.pomdp.alpha import AlphaVectorsTooLarge, alpha_survival_dp, alpha_value_iteration
    from survival_em.pomdp.belief_planning import belief_survival_dp, belief_value_iteration
    from survival_em.pomdp.belief_space import BeliefSpaceTooLarge
    from survival_em.worlds.pomdps import tiger_pomdp

    for warm in (alpha_value_iteration, alpha_survival_dp):  # numba's cache and highspy, loaded
        warm(_model("4x3.95"), 3, tree_depth=1)
        warm(tiger_pomdp(), 3, tree_depth=1)
    model = _model(name)
    conn.send("ready")
    survival = objective == "log_survival"
    t0 = time.perf_counter()
    try:
        if route == "enumerate":
            res = (belief_survival_dp if survival else belief_value_iteration)(model, horizon)
            value = res.log_survival if survival else res.value
            size = f"{res.space.total_nodes} nodes"
        else:
            kw = {"tree_depth": 1} if route != "tree+alpha" else {}
            if route in ("alpha own states", "alpha flat"):
                kw["form"] = "model" if route == "alpha own states" else "flat"
            plan = (alpha_survival_dp if survival else alpha_value_iteration)(model, horizon, **kw)
            value = plan.value
            most = max(plan.n_vectors, default=0)
            size = f"{most} vec, {plan.lps} LPs" + (f", k={plan.tree_depth}" if route == "tree+alpha" else "")
    except (BeliefSpaceTooLarge, AlphaVectorsTooLarge):
        conn.send(("too large", "", None))
        return
    conn.send((f"{time.perf_counter() - t0:.3f}", size, value))


def _run_bounds(name: str, n_beliefs, objective: str, horizon: int, conn) -> None:
    """``n_beliefs``: an int (the sampled beliefs alone), or (n_beliefs, budget s) for the search."""
    from survival_em.pomdp.bounds import pomdp_bounds

    n, budget = n_beliefs if isinstance(n_beliefs, tuple) else (n_beliefs, None)
    pomdp_bounds(_model("tiger.95"), 3, objective)  # warm-up (imports, caches)
    pomdp_bounds(_model("tiger.95"), 3, objective, max_trials=2)
    model = _model(name)
    conn.send("ready")
    t0 = time.perf_counter()
    kw = {} if budget is None else {"time_budget": budget, "progress": False}
    b = pomdp_bounds(model, horizon, objective, n_beliefs=n, **kw)
    conn.send((f"{time.perf_counter() - t0:.1f}", (b.lower, b.upper, b.informed_upper, b.trials), b.lower))


def _cell(name: str, route, objective: str, horizon: int, timeout: float, target=None):
    """One call in a fresh process (its warm-up excluded), stopped after ``timeout`` seconds."""
    ctx = mp.get_context("spawn")
    receive, send = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=target or _run, args=(name, route, objective, horizon, send))
    proc.start()
    try:
        if not receive.poll(120.0) or receive.recv() != "ready" or not receive.poll(timeout):
            return "timeout", "", None
        return receive.recv()
    except EOFError:  # the process died
        return "failed", "", None
    finally:
        if proc.is_alive():
            proc.terminate()
        proc.join()


def _pomdp_py_model(model):
    """pomdp-py's value arguments (S, A, Z, T, O, R, gamma) over ``model`` 's own arrays."""
    import numpy as np
    import pomdp_py

    trans, obs = model.dense_transitions(), model.observations.toarray()
    reward = np.asarray(model.reward)

    class T(pomdp_py.TransitionModel):
        def probability(self, next_state, state, action):
            return float(trans[action, state, next_state])

    class O(pomdp_py.ObservationModel):  # noqa: E742 (pomdp-py's name)
        def probability(self, observation, next_state, action):
            return float(obs[next_state, observation])

    class R(pomdp_py.RewardModel):
        def sample(self, state, action, next_state):
            return float(reward[state, action])

    return (list(range(model.n_states)), list(range(model.n_actions)),
            list(range(model.n_observations)), T(), O(), R(), 1.0)


def _run_pomdp_py(name: str, solver: str, objective: str, horizon: int, conn) -> None:
    from survival_em.pomdp.alpha import alpha_value_iteration

    model = _model(name)
    offset = model.metadata.get("reward_offset", 0.0)
    if solver == "pomdp-py":
        from pomdp_py.algorithms.value_function import value

        args = _pomdp_py_model(model)
        b0 = {s: float(p) for s, p in enumerate(model.initial)}
        value(b0, *args, horizon=1)  # warm-up
    else:
        alpha_value_iteration(model, 2)  # warm-up (imports, numba's cache)
    conn.send("ready")
    t0 = time.perf_counter()
    if solver == "pomdp-py":
        v = value(b0, *args, horizon=horizon)
    else:
        v = alpha_value_iteration(model, horizon).value
    conn.send((f"{time.perf_counter() - t0:.4f}", "", v + horizon * offset))


def _pomdp_py_table(args, argv) -> list[str]:
    lines = [f"bench_alpha.py --pomdp-py, {datetime.date.today()}, "
             f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores; command: "
             f"python benchmarks/bench_alpha.py {' '.join(argv or sys.argv[1:])}", "",
             "| model | H | pomdp-py value() s | value | alpha_value_iteration s | value | difference |",
             "|" + " --- |" * 7]
    print("\n".join(lines), flush=True)
    for h in range(1, args.pomdp_py_horizons + 1):
        theirs = _cell("tiger.95", "pomdp-py", "expected_log_reward", h, args.timeout, target=_run_pomdp_py)
        ours = _cell("tiger.95", "ours", "expected_log_reward", h, args.timeout, target=_run_pomdp_py)
        diff = (f"{abs(theirs[2] - ours[2]):.2e}" if theirs[2] is not None and ours[2] is not None
                else "—")
        show = [f"{x[2]:.12g}" if x[2] is not None else "—" for x in (theirs, ours)]
        row = f"| tiger.95 | {h} | {theirs[0]} | {show[0]} | {ours[0]} | {show[1]} | {diff} |"
        print(row, flush=True)
        lines.append(row)
    return lines


def _paper_grid_table(args, argv) -> list[str]:
    import numpy as np

    from survival_em import paper_grid, survival_dp, value_iteration

    t0 = time.perf_counter()
    model = paper_grid()
    build = time.perf_counter() - t0
    t0 = time.perf_counter()
    obs = model.observations
    one_hot = bool(np.all(np.diff(obs.indptr) == 1) and np.all(obs.data == 1.0))
    o_of = obs.indices
    start = np.flatnonzero(model.initial > 0)
    roots_ok = len(np.unique(o_of[start])) == len(start)
    tm = model.transition_matrix  # rows s·A + a
    rows = np.repeat(np.arange(tm.shape[0]), np.diff(tm.indptr))
    keys = rows.astype(np.int64) * model.n_observations + o_of[tm.indices]
    steps_ok = len(np.unique(keys)) == len(keys)
    lemma = time.perf_counter() - t0
    h = args.bounds_horizon
    t0 = time.perf_counter()
    observed = model.fully_observed()
    vi, dp = value_iteration(observed, h).value, survival_dp(observed, h).log_survival
    plan = time.perf_counter() - t0
    lines = [f"bench_alpha.py --paper-grid, {datetime.date.today()}, "
             f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores; command: "
             f"python benchmarks/bench_alpha.py {' '.join(argv or sys.argv[1:])}", "",
             f"paper_grid(): S = {model.n_states}, O = {model.n_observations}, built in {build:.1f} s; "
             f"Q6 lemma on every state: observations one-hot {one_hot}, o₀ from one state "
             f"{roots_ok}, (s, a, o') → one s' {steps_ok} ({lemma:.1f} s)", "",
             "| objective | T | lower | upper | gap | how | s |", "|" + " --- |" * 7]
    exact = one_hot and roots_ok and steps_ok
    how = "Q6: = fully observed optimum" if exact else "lemma fails: MDP is an upper bound only"
    for name, v in (("expected_log_reward", vi), ("log_survival", dp)):
        lo = f"{v:.10f}" if exact else "—"
        lines.append(f"| {name} | {h} | {lo} | {v:.10f} | {0.0 if exact else '—'} | {how} | {plan:.1f} |")
    if args.memoryless_budget:
        from survival_em.pomdp.memoryless_opt import optimise_memoryless

        t0 = time.perf_counter()
        res = optimise_memoryless(model, h, "mirror", gtol=1e-10, budget=args.memoryless_budget)
        lines.append(f"| log_survival, best memoryless found (mirror) | {h} | {res.log_survival:.10f} "
                     f"| | | KKT residual {res.kkt_residual:.2g} | {time.perf_counter() - t0:.1f} |")
    print("\n".join(lines), flush=True)
    return lines


#: The issue's goals for the bounds: (T·J_T gap relative to |value|, log P gap in nats, seconds).
BOUND_GOALS = (0.01, 0.01, 300.0)


def _bounds_table(args, argv) -> list[str]:
    names = [m for m in (args.models or "hallway,4x3.95").split(",") if m]
    search = args.budget is not None
    lines = [f"bench_alpha.py --bounds, {datetime.date.today()}, "
             f"{platform.processor() or platform.machine()}, "
             f"{os.cpu_count()} cores, python {platform.python_version()}; "
             f"command: python benchmarks/bench_alpha.py {' '.join(argv or sys.argv[1:])}", "",
             "| model | objective | T | beliefs/depth | " + ("budget s | trials | " if search else "")
             + "lower | upper | fast informed | gap | gap / abs(lower) | s | goal |",
             "|" + " --- |" * (13 if search else 11)]
    print("\n".join(lines), flush=True)
    for name in names:
        for objective in args.objectives.split(","):
            for n in (int(x) for x in args.n_beliefs.split(",")):
                cell = (n, args.budget) if search else n
                timeout = args.timeout if not search else max(args.timeout, args.budget + 120.0)
                secs, bracket, _ = _cell(name, cell, objective, args.bounds_horizon, timeout,
                                         target=_run_bounds)
                head = f"| {name} | {objective} | {args.bounds_horizon} | {n} | "
                if not isinstance(bracket, tuple):
                    row = head + ("— | — | " if search else "") + f"— | — | — | — | — | {secs} | no |"
                else:
                    lo, up, fib, trials = bracket
                    gap, rel = up - lo, (up - lo) / max(abs(lo), 1e-300)
                    ok = (rel <= BOUND_GOALS[0] if objective == "expected_log_reward"
                          else gap <= BOUND_GOALS[1]) and float(secs) <= BOUND_GOALS[2]
                    row = (head + (f"{args.budget:g} | {trials} | " if search else "")
                           + f"{lo:.6f} | {up:.6f} | {fib:.6f} | {gap:.4g} | {100 * rel:.3g} % | {secs} | "
                           + ("yes" if ok else "no") + " |")
                print(row, flush=True)
                lines.append(row)
    return lines


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--timeout", type=float, default=120.0, help="seconds per call (default 120)")
    parser.add_argument("--models", help="comma-separated names of MODELS (default all; "
                                          "with --bounds: hallway,4x3.95)")
    parser.add_argument("--objectives", default="expected_log_reward,log_survival")
    parser.add_argument("--horizons", help="comma-separated T (default: each model's list)")
    parser.add_argument("--routes", default=",".join(ROUTES), help="comma-separated, of " + ", ".join(ROUTES))
    parser.add_argument("--out", type=Path, help="also write the table (Markdown) here")
    parser.add_argument("--bounds", action="store_true", help="the certified bounds' table instead")
    parser.add_argument("--bounds-horizon", type=int, default=50, help="T of --bounds (default 50)")
    parser.add_argument("--n-beliefs", default="64,256", help="beliefs per depth of --bounds")
    parser.add_argument("--budget", type=float, help="--bounds: seconds of the anytime search "
                                                     "(pomdp_bounds(time_budget=...)); the call's timeout is "
                                                     "max(--timeout, budget + 120)")
    parser.add_argument("--pomdp-py", action="store_true", help="the pomdp-py comparison instead")
    parser.add_argument("--paper-grid", action="store_true", help="the paper grid's bracket instead")
    parser.add_argument("--memoryless-budget", type=float, help="--paper-grid: seconds of mirror ascent")
    parser.add_argument("--pomdp-py-horizons", type=int, default=4, help="H = 1 .. this (default 4)")
    args = parser.parse_args(argv)
    if args.bounds or args.pomdp_py or args.paper_grid:
        lines = (_bounds_table if args.bounds else _pomdp_py_table if args.pomdp_py
                 else _paper_grid_table)(args, argv)
        if args.out:
            args.out.write_text("\n".join(lines) + "\n", encoding="utf-8")
        return 0
    names = [m for m in (args.models or ",".join(MODELS)).split(",") if m]
    routes = [r for r in args.routes.split(",") if r]
    if set(routes) - set(ROUTES):
        parser.error(f"--routes: unknown {sorted(set(routes) - set(ROUTES))}; expected some of {ROUTES}")
    unknown = [m for m in names if m not in MODELS]
    if unknown:
        parser.error(f"--models: unknown {unknown}; expected some of {list(MODELS)}")
    lines = [f"bench_alpha.py, {datetime.date.today()}, {platform.processor() or platform.machine()}, "
             f"{os.cpu_count()} cores, python {platform.python_version()}; "
             f"command: python benchmarks/bench_alpha.py {' '.join(argv or sys.argv[1:])}", "",
             "| model | objective | T | " + " | ".join(f"{r} s" for r in routes) + " | value |",
             "|" + " --- |" * (4 + len(routes))]
    print("\n".join(lines), flush=True)
    for name in names:
        for objective in args.objectives.split(","):
            stopped = set()
            horizons = [int(h) for h in args.horizons.split(",")] if args.horizons else MODELS[name]
            for horizon in horizons:
                cells, value = [], None
                for route in routes:
                    if route in stopped:
                        cells.append("—")
                        continue
                    secs, size, val = _cell(name, route, objective, horizon, args.timeout)
                    if val is None:
                        stopped.add(route)
                    value = val if value is None else value
                    cells.append(f"{secs} ({size})" if size else secs)
                shown = f"{value:.10g}" if value is not None else "—"
                row = f"| {name} | {objective} | {horizon} | " + " | ".join(cells) + f" | {shown} |"
                print(row, flush=True)
                lines.append(row)
    if args.out:
        args.out.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
