"""The recursion engine on the paper grid against its baselines and the bandwidth floor (issue 14).

    python benchmarks/bench_kernels.py [--horizon 100] [--repeats 5] [--no-storm] [--huge-pages]

One process, every row timed in rounds that interleave the rows (so a noisy neighbour
slows them alike), each row's figure the median over the rounds:

* floor: a streaming read of the transition matrix's arrays (data, indices, indptr) split
  over the cores (numpy ``bitwise_xor.reduce`` over 8-byte words: no arithmetic to wait on):
  the time no step that reads the matrix as stored can beat; and the same for the arrays a
  CSR walk streams through the codebook (one- or two-byte codes instead of the 8-byte
  coefficients: ``survival_em.core.kernels.codebook``). The numba kernels read the paper
  grid through its row templates (``survival_em.core._templates``: a 2-byte template number
  per row, the 1,368 templates in cache), which goes below both floors; the CSR rows show
  what the templates gain;
* per step: the hard backup (VI), the survival-DP step, the soft E-step step (writes π_Q and
  log π_Q), the soft step with the record columns (EM), one ``evaluate`` forward step; numba
  kernels (through the codebook, and reading the stored coefficients) and numpy;
* whole calls at T: the plain stacked-CSR loop ``v = (r + (M @ v).reshape(S, A)).max(1)``,
  ``value_iteration``, Storm's ``R{"reward"}max=? [C<=T]`` (check time only, model built once),
  ``run_em(iterations=1)`` (the E-step and the record of the new policy), ``evaluate``, one
  exact value and gradient of −F for memoryless logits (``neg_free_energy_and_grad``);
* peak memory of ``run_em(iterations=1)`` in a fresh subprocess (VmHWM after the model is
  built and the counter reset), against the policy tables (π and log π, 2·T·S·A·8 bytes)
  plus the model's arrays.

Ratios against the goals of issue 14 are printed at the end. Like the command-line tools, the
bench runs with transparent huge pages off (``survival_em.core.resources.huge_pages_off``: a
fresh huge page's first touch is slow on virtual machines); ``--huge-pages`` keeps them.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from survival_em import evaluate, uniform_policy, value_iteration  # noqa: E402
from survival_em.core import kernels as _kernels  # noqa: E402
from survival_em.core.backups import log_of  # noqa: E402
from survival_em.core.resources import huge_pages_off  # noqa: E402
from survival_em.mdp.em import run_em  # noqa: E402
from survival_em.pomdp.gradient import neg_free_energy_and_grad  # noqa: E402
from survival_em.worlds.grid import paper_grid  # noqa: E402

MEMORY_CHILD = r"""
import json, sys, numpy as np
sys.path.insert(0, sys.argv[2])
from survival_em.mdp.em import run_em
from survival_em.worlds.grid import paper_grid
horizon = int(sys.argv[1])
model = paper_grid().fully_observed()
model.backward_operator, model.forward_operator, model.reward, model.log_initial
run_em(model, 2, 1, progress=False)  # compile and cache the kernels, build the row excess
def status(key):
    for line in open("/proc/self/status"):
        if line.startswith(key):
            return int(line.split()[1]) * 1024
open("/proc/self/clear_refs", "w").write("5")
base = status("VmRSS")
run_em(model, horizon, 1, progress=False)
print(json.dumps({"peak": status("VmHWM") - base}))
"""


def words(arr: np.ndarray) -> np.ndarray:
    raw = arr.view(np.uint8)
    return raw[: raw.size // 8 * 8].view(np.uint64)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--horizon", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--no-storm", action="store_true")
    parser.add_argument("--huge-pages", action="store_true",
                        help="keep transparent huge pages (the tools turn them off)")
    args = parser.parse_args()
    huge = args.huge_pages or not huge_pages_off()  # on unless turned off here
    horizon = args.horizon
    cores = len(os.sched_getaffinity(0))
    model = paper_grid().fully_observed()
    n_s, n_a = model.n_states, model.n_actions
    tm = model.transition_matrix
    _ = model.backward_operator, model.forward_operator  # build the cached operators
    matrix_bytes = tm.data.nbytes + tm.indices.nbytes + tm.indptr.nbytes
    fwd = model.forward_operator.matrix
    fwd_bytes = fwd.data.nbytes + fwd.indices.nbytes + fwd.indptr.nbytes

    pool = ThreadPoolExecutor(cores)
    parts = [p for arr in (tm.data, tm.indices, tm.indptr) for p in np.array_split(words(arr), cores)]

    def floor():
        list(pool.map(np.bitwise_xor.reduce, parts))

    book = _kernels.codebook(tm.data) if _kernels.HAVE_NUMBA else None
    coded = [] if book is None else [
        p for arr in (book[0], tm.indices, tm.indptr) for p in np.array_split(words(arr), cores)]
    coded_bytes = 0 if book is None else book[0].nbytes + tm.indices.nbytes + tm.indptr.nbytes

    def coded_floor():
        list(pool.map(np.bitwise_xor.reduce, coded))

    rng = np.random.default_rng(0)
    z = -rng.random(n_s) * 10
    prior = uniform_policy(model).table
    log_prior = log_of(prior)
    out_p, out_log = np.empty_like(prior), np.empty_like(prior)
    rec = (-rng.random(n_s), -rng.random(n_s))
    weights = rng.random((n_s, n_a))
    log_w = -rng.random((n_s, n_a)) * 5
    scaled = np.exp(log_w)
    r, m_csr = model.reward, tm
    uniform = uniform_policy(model)

    def plain_vi():
        v = np.zeros(n_s)
        for _ in range(horizon):
            v = (r + (m_csr @ v).reshape(n_s, n_a)).max(1)
        return v

    def with_backend(name, fn):
        def run():
            with _kernels.use_backend(name):
                return fn()
        return run

    backends = ["numba", "numpy"] if _kernels.HAVE_NUMBA else ["numpy"]
    rows = {"floor: stream the matrix arrays": floor}
    if book is not None:
        rows["floor: stream the codebook arrays"] = coded_floor

    def stored(fn, codebook=False):
        def run():
            with (_kernels.use_backend("numba"), _kernels.use_codebook(codebook),
                  _kernels.use_templates(False)):
                return fn()
        return run

    if _kernels.HAVE_NUMBA:
        rows["[numba, CSR stored f64] hard step"] = stored(lambda: _kernels.hard_backup(model, z))
        rows["[numba, CSR codebook] hard step"] = stored(lambda: _kernels.hard_backup(model, z),
                                                         codebook=True)
        rows["[numba, CSR stored f64] soft step + record"] = stored(lambda: _kernels.em_backup(
            model, z, False, prior, log_prior, out_p, out_log, record=rec, offsets=(-5.0, -3.0)))
        rows["[numba, CSR codebook] soft step + record"] = stored(lambda: _kernels.em_backup(
            model, z, False, prior, log_prior, out_p, out_log, record=rec, offsets=(-5.0, -3.0)),
            codebook=True)
    for b in backends:
        rows[f"[{b}] hard step (VI)"] = with_backend(b, lambda: _kernels.hard_backup(model, z))
        rows[f"[{b}] survival-DP step"] = with_backend(b, lambda: _kernels.log_hard_backup(model, z))
        rows[f"[{b}] soft step (E-step)"] = with_backend(b, lambda: _kernels.em_backup(
            model, z, False, prior, log_prior, out_p, out_log))
        rows[f"[{b}] soft step + record (EM)"] = with_backend(b, lambda: _kernels.em_backup(
            model, z, False, prior, log_prior, out_p, out_log, record=rec, offsets=(-5.0, -3.0)))
        rows[f"[{b}] evaluate forward step"] = with_backend(b, lambda: _kernels.forward_step(
            model, weights, log_w, 0.0, scaled))
    per_step = list(rows)
    rows["plain scipy loop VI, T"] = plain_vi
    b = backends[0]
    rows[f"[{b}] value_iteration, T"] = with_backend(b, lambda: value_iteration(model, horizon))
    rows[f"[{b}] run_em(iterations=1), T"] = with_backend(
        b, lambda: run_em(model, horizon, 1, progress=False))
    rows[f"[{b}] evaluate, T"] = with_backend(b, lambda: evaluate(model, uniform, horizon))
    vi_policy = value_iteration(model, horizon).policy
    rows[f"[{b}] evaluate (VI's deterministic policy), T"] = with_backend(
        b, lambda: evaluate(model, vi_policy, horizon))
    phi = 0.1 * rng.standard_normal((model.n_observations, n_a))  # memoryless logits
    theta = np.zeros_like(phi)
    rows["[numba] value + gradient (memoryless), T"] = lambda: neg_free_energy_and_grad(
        model, phi, theta, horizon, backend="auto")
    storm_model = None
    if not args.no_storm:
        try:
            import stormpy

            from survival_em.verify.storm import storm_model as build_storm

            storm_model = build_storm(model, dead_state=False)
            reward_name = "reward"
            prop = stormpy.parse_properties(f'R{{"{reward_name}"}}max=? [C<={horizon}]')[0]

            def storm_vi():
                return stormpy.model_checking(storm_model, prop, only_initial_states=False)

            rows["Storm Rmax=? [C<=T] (check only), T"] = storm_vi
        except Exception as err:  # noqa: BLE001 - report and go on without Storm
            print(f"Storm skipped: {err!r}")

    print(f"{len(rows)} rows, warming up", flush=True)
    for fn in rows.values():  # warm-up: compile, cache, build
        fn()
    times: dict[str, list[float]] = {k: [] for k in rows}
    cpu: dict[str, list[float]] = {k: [] for k in rows}
    for k in range(args.repeats):
        print(f"round {k + 1}/{args.repeats}", flush=True)
        for name, fn in rows.items():
            t0, c0 = time.perf_counter(), time.process_time()
            fn()
            times[name].append(time.perf_counter() - t0)
            cpu[name].append(time.process_time() - c0)
    med = {k: float(np.median(v)) for k, v in times.items()}
    med_cpu = {k: float(np.median(v)) for k, v in cpu.items()}

    child = subprocess.run([sys.executable, "-c", MEMORY_CHILD, str(horizon), str(ROOT)],
                           capture_output=True, text=True)
    peak = json.loads(child.stdout)["peak"] if child.returncode == 0 else None
    tables = 2 * horizon * n_s * n_a * 8
    model_bytes = (matrix_bytes + fwd_bytes + model.reward.nbytes + model.initial.nbytes
                   + model.survival.nbytes)

    fl = med["floor: stream the matrix arrays"]
    print(f"paper grid: S={n_s}, A={n_a}, nnz={tm.nnz}; matrix {matrix_bytes / 2**20:.1f} MiB "
          f"(transpose {fwd_bytes / 2**20:.1f} MiB); {cores} cores; T={horizon}; "
          f"medians of {args.repeats} interleaved rounds; kernels default: {_kernels.backend()}; "
          f"transparent huge pages {'on' if huge else 'off'}")
    print(f"floor: {fl * 1e3:.2f} ms per read of the matrix "
          f"({matrix_bytes / fl / 1e9:.1f} GB/s on {cores} cores)")
    if book is not None:
        cf = med["floor: stream the codebook arrays"]
        print(f"codebook: {len(book[1])} distinct coefficients, {book[0].dtype} codes; the kernels "
              f"stream {coded_bytes / 2**20:.1f} MiB per step: {cf * 1e3:.2f} ms")
    ops = _kernels.matrix_operands(model) if _kernels.HAVE_NUMBA else ()
    if len(ops) == 5:
        print(f"row templates: {len(ops[1]) - 1} for {tm.shape[0]} rows, {ops[1][-1]} entries; "
              f"a step streams {ops[0].nbytes / 2**20:.1f} MiB of template numbers")
    try:
        load = os.getloadavg()[0]
    except OSError:  # pragma: no cover - platforms without a load average
        load = float("nan")
    print(f"load average (1 min) at the end: {load:.2f}")
    print()
    print(f"{'row':<44} {'median ms':>10} {'× floor':>8} {'per step ms':>12} {'CPU ms/step':>12}")
    print("-" * 91)
    for name in rows:
        steps = 1 if name in per_step else horizon
        ms = med[name] * 1e3
        print(f"{name:<44} {ms:>10.2f} {med[name] / steps / fl:>8.2f} {ms / steps:>12.3f} "
              f"{med_cpu[name] * 1e3 / steps:>12.3f}")
    if peak is not None:
        print(f"\npeak memory of run_em(iterations=1): {peak / 2**20:.0f} MiB; tables (π, log π) "
              f"{tables / 2**20:.0f} MiB + model {model_bytes / 2**20:.0f} MiB = "
              f"{(tables + model_bytes) / 2**20:.0f} MiB; ratio {peak / (tables + model_bytes):.2f}")
    else:
        print(f"\npeak memory: child failed: {child.stderr[-500:]}")

    plain = med["plain scipy loop VI, T"]
    goals = [
        ("VI ≥ 3× faster than the plain loop", plain / med[f"[{b}] value_iteration, T"], 3.0, "≥"),
        ("hard step ≤ 1.3× floor", med[f"[{b}] hard step (VI)"] / fl, 1.3, "≤"),
        *([("(hard step ≤ 1.3× the codebook arrays' floor)", med[f"[{b}] hard step (VI)"]
            / med["floor: stream the codebook arrays"], 1.3, "≤")] if book is not None else []),
        ("one EM iteration ≤ 1.0× plain loop VI", med[f"[{b}] run_em(iterations=1), T"] / plain,
         1.0, "≤"),
        ("value + gradient ≤ 0.6× plain loop VI",
         med["[numba] value + gradient (memoryless), T"] / plain, 0.6, "≤"),
        ("soft step ≤ 1.2× hard step", med[f"[{b}] soft step (E-step)"]
         / med[f"[{b}] hard step (VI)"], 1.2, "≤"),
    ]
    storm_key = "Storm Rmax=? [C<=T] (check only), T"
    if storm_key in med:
        goals.insert(1, ("VI ≥ 3× faster than Storm", med[storm_key]
                         / med[f"[{b}] value_iteration, T"], 3.0, "≥"))
    if peak is not None:
        goals.append(("peak memory ≤ 1.5× tables + model", peak / (tables + model_bytes), 1.5, "≤"))
    print(f"\ngoals of issue 14 ({b} kernels):")
    for name, ratio, target, sense in goals:
        met = ratio >= target if sense == "≥" else ratio <= target
        print(f"  {name:<42} {ratio:>6.2f}   {'met' if met else 'NOT met'}")


if __name__ == "__main__":
    main()
