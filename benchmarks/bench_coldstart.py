"""Cold against warm start: each command in a fresh interpreter, with an empty and a filled
numba cache.

    python benchmarks/bench_coldstart.py [--repeats 2] [--rows quick,em,random3,grid]
                                         [--kernels auto|numba|numpy] [--append]

A *cold* run gets a new empty ``NUMBA_CACHE_DIR`` (numba then compiles every kernel the run
calls, as on the first run after an install); the *warm* runs reuse the directory the cold
run filled. Each figure is the best of ``--repeats`` runs (a fresh cache for every cold
one). The rows: the README's two-state quick start (its first ``python`` block) and its EM
block (the second), ``verify --model random:3`` and the default ``verify`` (the paper grid;
the longest, so last). Issue 21 asks for: cold quick start ≤ 5 s, cold ``random:3`` ≤ 10 s,
cold ``verify`` ≤ 1.3× the warm one.

The table is printed with the date, the CPU, the load average before and after, the numba
version and the command line; ``--append`` also appends it to benchmarks/RESULTS.md.

``--crossover`` instead times warm public calls (value iteration, the survival DP, evaluate,
EM) on sparse models of growing size (8 successors a row, 4 actions) with
``SURVIVAL_EM_KERNELS=numba`` and ``numpy``, each in its own interpreter, after one untimed
call: the size below which numpy is as fast, which ``auto`` uses (core/_kernels.py).
Only public tools: subprocess and a wall clock.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "RESULTS.md"


def _readme_block(k: int) -> str:
    """The k-th ```python block of the README (0-based)."""
    blocks = re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(), re.S)
    return blocks[k]


def _rows() -> dict[str, tuple[str, list[str]]]:
    py = sys.executable
    return {
        "quick": ("README quick start (block 1)", [py, "-c", _readme_block(0)]),
        "em": ("README EM block (block 2)", [py, "-c", _readme_block(1)]),
        "random3": ("verify --model random:3",
                    [py, "-m", "survival_em.verify", "--model", "random:3", "--quiet"]),
        "grid": ("verify (paper grid)", [py, "-m", "survival_em.verify", "--quiet"]),
    }


def _run(argv: list[str], cache: str, kernels: str | None, cwd: str) -> float:
    env = {**os.environ, "NUMBA_CACHE_DIR": cache}
    if kernels is not None:
        env["SURVIVAL_EM_KERNELS"] = kernels
    start = time.perf_counter()
    proc = subprocess.run(argv, capture_output=True, text=True, cwd=cwd, env=env)
    elapsed = time.perf_counter() - start
    if proc.returncode != 0:
        raise SystemExit(f"{argv[1:3]} exited {proc.returncode}:\n{proc.stdout}{proc.stderr}")
    return elapsed


def _load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def _cpu() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
        name = next(ln.split(":", 1)[1].strip() for ln in out.splitlines()
                    if ln.startswith("Model name"))
    except (OSError, StopIteration):
        name = platform.processor() or "unknown CPU"
    return f"{name}, {os.cpu_count()} cores"


_CROSS = r"""
import sys, time
import numpy as np, scipy.sparse as sp
import survival_em as se
n_s, n_a, k, horizon, repeats = (int(x) for x in sys.argv[1:6])
rng = np.random.default_rng(0)
cols = rng.integers(0, n_s, (n_s * n_a, k))
cols.sort(axis=1)
rows = np.repeat(np.arange(n_s * n_a), k)
m = sp.csr_array((np.full(n_s * n_a * k, 1.0 / k), (rows, cols.reshape(-1))), shape=(n_s * n_a, n_s))
m.sum_duplicates()
surv = rng.choice([0.9, 0.99, 0.999, 1.0], n_s)
model = se.SurvivalModel(m, surv, initial=np.full(n_s, 1.0 / n_s))
pol = se.uniform_policy(model)
calls = {"VI": lambda: se.value_iteration(model, horizon),
         "DP": lambda: se.survival_dp(model, horizon),
         "evaluate": lambda: se.evaluate(model, pol, horizon),
         "EM": lambda: se.run_em(model, horizon, 2, progress=False)}
for name, fn in calls.items():
    fn()
    best = min((lambda t0: (fn(), time.perf_counter() - t0)[1])(time.perf_counter())
               for _ in range(repeats))
    print(name, m.nnz, best)
"""


def crossover(sizes: list[int], horizon: int, repeats: int) -> None:
    """Warm numba against numpy per public call and model size (module docstring)."""
    print(f"{_cpu()}, load {_load()}; horizon {horizon}, best of {repeats}, A = 4, 8 successors")
    print("| S | nnz | call | numba ms | numpy ms | numpy / numba |")
    print("| --- | --- | --- | --- | --- | --- |")
    for n_s in sizes:
        res = {}
        for kern in ("numba", "numpy"):
            env = {**os.environ, "SURVIVAL_EM_KERNELS": kern}
            out = subprocess.run([sys.executable, "-c", _CROSS, str(n_s), "4", "8", str(horizon),
                                  str(repeats)], capture_output=True, text=True, env=env)
            if out.returncode:
                raise SystemExit(out.stderr)
            for ln in out.stdout.split("\n"):
                if ln:
                    name, nnz, t = ln.split()
                    res.setdefault(name, {})[kern] = float(t)
        for name, t in res.items():
            print(f"| {n_s} | {nnz} | {name} | {1e3 * t['numba']:.2f} | {1e3 * t['numpy']:.2f} | "
                  f"{t['numpy'] / t['numba']:.2f} |", flush=True)
    print(f"load after {_load()}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--rows", default="quick,em,random3,grid")
    parser.add_argument("--kernels", default=None, help="SURVIVAL_EM_KERNELS for the runs "
                        "(default: the environment's, else the library's default)")
    parser.add_argument("--append", action="store_true", help="append to benchmarks/RESULTS.md")
    parser.add_argument("--crossover", default=None, metavar="S,S,...",
                        help="time warm calls per backend on these model sizes instead")
    parser.add_argument("--horizon", type=int, default=50)
    args = parser.parse_args()
    if args.crossover:
        crossover([int(x) for x in args.crossover.split(",")], args.horizon, max(3, args.repeats))
        return
    table = _rows()
    wanted = [r for r in args.rows.split(",") if r]
    load_before = _load()
    lines = []
    with tempfile.TemporaryDirectory() as tmp:
        for key in wanted:
            name, argv = table[key]
            cold, warm = [], []
            for k in range(args.repeats):
                cache = tempfile.mkdtemp(dir=tmp, prefix=f"{key}{k}-")
                cold.append(_run(argv, cache, args.kernels, tmp))
                warm.append(_run(argv, cache, args.kernels, tmp))
                shutil.rmtree(cache)
            c, w = min(cold), min(warm)
            lines.append(f"| {name} | {c:.1f} | {w:.1f} | {c / w:.2f} |")
            print(lines[-1], flush=True)
    import numba

    kernels = args.kernels or os.environ.get("SURVIVAL_EM_KERNELS", "default")
    head = (f"{datetime.datetime.now(datetime.UTC):%Y-%m-%d %H:%M} UTC, {_cpu()}, "
            f"load {load_before} before, {_load()} after; numba {numba.__version__}, "
            f"SURVIVAL_EM_KERNELS={kernels}; best of {args.repeats}; "
            f"`python benchmarks/bench_coldstart.py --repeats {args.repeats} --rows {args.rows}`")
    out = "\n".join([head, "", "| command | cold s | warm s | cold / warm |",
                     "| --- | --- | --- | --- |", *lines, ""])
    print()
    print(out)
    if args.append:
        with RESULTS.open("a") as f:
            f.write("\n" + out)


if __name__ == "__main__":
    main()
