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

seconds: wall time (time.perf_counter) of one call, model loading excluded; "timeout" past
``--timeout``; "too large" when the tree or a vector set exceeds its limit. The value column
is the first route's optimum (the routes agree to 1e-10: tests/pomdp/test_alpha.py). A
Cassandra file's value in its own units is value + T·``metadata["reward_offset"]``. Public API
only (survival_em.load, survival_em.pomdp.alpha, survival_em.pomdp.belief_planning).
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


def _cell(name: str, route: str, objective: str, horizon: int, timeout: float):
    """One call in a fresh process (its warm-up excluded), stopped after ``timeout`` seconds."""
    ctx = mp.get_context("spawn")
    receive, send = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_run, args=(name, route, objective, horizon, send))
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


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--timeout", type=float, default=120.0, help="seconds per call (default 120)")
    parser.add_argument("--models", default=",".join(MODELS), help="comma-separated names of MODELS")
    parser.add_argument("--objectives", default="expected_log_reward,log_survival")
    parser.add_argument("--horizons", help="comma-separated T (default: each model's list)")
    parser.add_argument("--routes", default=",".join(ROUTES), help="comma-separated, of " + ", ".join(ROUTES))
    parser.add_argument("--out", type=Path, help="also write the table (Markdown) here")
    args = parser.parse_args(argv)
    names = [m for m in args.models.split(",") if m]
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
