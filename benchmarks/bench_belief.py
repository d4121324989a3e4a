"""Size and enumeration time of the reachable belief space against the horizon.

Run from the repository root::

    python benchmarks/bench_belief.py [--repeats 3] [--max-nodes 250000]

For each model and horizon T, both belief processes of ``survival_em.pomdp.belief_space``
are enumerated (``belief_space(model, T, process=...)``): "no-death" (the
belief of the process without death, for T·J_T) and "survival" (the belief
conditioned on having survived, for log P(Ā_T)). Reported per row:

* nodes: belief nodes over all depths 0 … T−1, and at the last depth T−1;
* cand.: beliefs computed before merging (all depths), and the ratio cand./nodes;
* enum s: the best of ``--repeats`` wall times (time.perf_counter) of the
  enumeration;
* plan s: one belief-space planner on the enumerated space
  (``belief_value_iteration`` for no-death, ``belief_survival_dp`` for survival);
* optimum: the planner's value (max T·J_T, or max log P(Ā_T)).

Models: the noisy grid (``noisy_grid_pomdp()``, q = 0.25: 1 008 states, 288
observations), the small paper grid (``small_paper_grid()``: point-mass beliefs,
1 584 states) and a seeded random POMDP (``random_model(0, 5, 2, 3)``: dense
random observation probabilities, so beliefs almost never merge and the tree
grows as (A·O)^t) and the tiger (``tiger_pomdp()``: a belief is the hint count
since the last opening, so the space grows linearly in T). A horizon past ``--max-nodes`` is reported as such
(``BeliefSpaceTooLarge``) and ends that model's rows. Public tools only: numpy,
scipy and survival_em.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
try:
    import survival_em  # noqa: F401
except ImportError:  # running from a checkout that is not installed
    sys.path.insert(0, str(ROOT))

from survival_em.pomdp.belief_planning import belief_survival_dp, belief_value_iteration  # noqa: E402
from survival_em.pomdp.belief_space import BeliefSpaceTooLarge, belief_space  # noqa: E402
from survival_em.worlds.pomdps import noisy_grid_pomdp, small_paper_grid, tiger_pomdp  # noqa: E402
from survival_em.worlds.random_models import random_model  # noqa: E402

MODELS = {
    "noisy grid q=0.25": (lambda: noisy_grid_pomdp(0.25), (2, 4, 8, 12, 16, 24, 32)),
    "small paper grid": (small_paper_grid, (2, 4, 8, 12, 16, 24, 32)),
    "random S5 A2 O3": (lambda: random_model(0, 5, 2, 3), (2, 3, 4, 5, 6, 7, 8)),
    "tiger": (tiger_pomdp, (4, 8, 16, 32, 64)),
}


def _row(name: str, model, horizon: int, process: str, repeats: int, max_nodes: int):
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        space = belief_space(model, horizon, process=process, max_nodes=max_nodes)
        best = min(best, time.perf_counter() - t0)
    t0 = time.perf_counter()
    if process == "no-death":
        value = belief_value_iteration(model, horizon, space=space).value
    else:
        value = belief_survival_dp(model, horizon, space=space).log_survival
    plan = time.perf_counter() - t0
    cand = sum(layer.n_candidates for layer in space.layers)
    return (f"{name:<19} {process:<9} {horizon:>3} {space.total_nodes:>9} {space.n_nodes[-1]:>8} "
            f"{cand:>10} {cand / space.total_nodes:>6.2f} {best:>8.3f} {plan:>7.3f} {value:>12.6f}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--max-nodes", type=int, default=250_000)
    args = parser.parse_args(argv)
    print(f"# {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"python {platform.python_version()}, numpy {np.__version__}")
    print(f"{'model':<19} {'process':<9} {'T':>3} {'nodes':>9} {'at T-1':>8} {'cand.':>10} "
          f"{'ratio':>6} {'enum s':>8} {'plan s':>7} {'optimum':>12}")
    for name, (build, horizons) in MODELS.items():
        model = build()
        for process in ("no-death", "survival"):
            for horizon in horizons:
                try:
                    print(_row(name, model, horizon, process, args.repeats, args.max_nodes), flush=True)
                except BeliefSpaceTooLarge as err:
                    print(f"{name:<19} {process:<9} {horizon:>3}  too large: {err}", flush=True)
                    break
    return 0


if __name__ == "__main__":
    sys.exit(main())
