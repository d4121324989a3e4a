"""Exact −F(φ, θ) and its gradient on the paper grid, and one full gradient E-step.

    python benchmarks/bench_gradient.py [--horizon 100] [--repeats 3] [--fsc-nodes 2]
                                        [--maxiter 200] [--gtol 1e-8] [--ftol 1e-13]
                                        [--skip-e-step]

Rows:

* plain VI loop: the baseline of issue 14, T steps of the stacked-CSR scipy loop
  ``v = (r + (M @ v).reshape(S, A)).max(1)`` (one thread), median of ``--repeats``.
* value + gradient (memoryless): one call of ``neg_free_energy_and_grad`` with π_φ(a|o)
  a softmax over the grid's 38,880 observations x 5 actions (φ: small random logits,
  θ = 0 the uniform prior), with the fused numba kernels (``backend="numba"``) and with
  the numpy / scipy steps (``backend="numpy"``); median of ``--repeats`` calls, the rows
  interleaved. ``value only`` skips the forward pass and the gradient. The column
  ``/ VI loop`` divides by the plain loop's time (issue 14's goal: ≤ 0.6 for value +
  gradient); ``max rel. diff`` compares the numba row with the numpy row.
* value + gradient (N-node controller): the same for ``fsc_neg_free_energy_and_grad``.
* gradient E-step: ``gradient_e_step`` from θ = 0 (warm start φ = θ), L-BFGS-B in
  preconditioned rounds with the stated stopping rule: converged when
  max_i |∂(−F)/∂φ_i| ≤ gtol or when a round improves −F by at most ftol·max(|−F|, 1), not
  converged after maxiter iterations (survival_em.pomdp.gradient.DEFAULT_INNER); its iterations,
  evaluations, wall time, the gain −F(φ, θ) − T·J_T(θ) and −F after k iterations.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from survival_em.pomdp.fsc import fsc_neg_free_energy_and_grad
from survival_em.pomdp.gradient import DEFAULT_INNER, neg_free_energy_and_grad
from survival_em.pomdp.gradient_em import gradient_e_step
from survival_em.worlds.grid import paper_grid


def _median_time(fn, repeats: int) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def _plain_vi(model, horizon: int) -> np.ndarray:
    """Issue 14's baseline: ``v = (r + (M @ v).reshape(S, A)).max(1)``, T times."""
    m, r = model.transition_matrix, model.reward
    v = np.zeros(model.n_states)
    for _ in range(horizon):
        v = (r + (m @ v).reshape(model.n_states, model.n_actions)).max(1)
    return v


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--horizon", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--fsc-nodes", type=int, default=2, help="0 skips the controller row")
    parser.add_argument("--skip-e-step", action="store_true", help="only the evaluation table")
    parser.add_argument("--maxiter", type=int, default=DEFAULT_INNER["maxiter"])
    parser.add_argument("--gtol", type=float, default=DEFAULT_INNER["gtol"])
    parser.add_argument("--ftol", type=float, default=DEFAULT_INNER["ftol"])
    args = parser.parse_args()
    horizon = args.horizon

    t0 = time.perf_counter()
    model = paper_grid()
    n_o, n_a = model.n_observations, model.n_actions
    theta = np.zeros((n_o, n_a))
    neg_free_energy_and_grad(model, theta, theta, 2)  # builds the model's cached sparse operators
    build = time.perf_counter() - t0
    print(f"paper grid: S = {model.n_states:,}, O = {n_o:,}, A = {n_a}, "
          f"nnz(P) = {model.transition_matrix.nnz:,}, T = {horizon} (built in {build:.1f} s)\n")

    rng = np.random.default_rng(0)
    phi = 0.1 * rng.standard_normal((n_o, n_a))
    for backend in ("numba", "numpy"):  # compile (or load the cached kernels) outside the timing
        neg_free_energy_and_grad(model, phi, theta, 3, backend=backend)
    cases = {
        "plain VI loop (baseline)": lambda: _plain_vi(model, horizon),
        "value + gradient, numba": lambda: neg_free_energy_and_grad(model, phi, theta, horizon,
                                                                    backend="numba"),
        "value + gradient, numpy": lambda: neg_free_energy_and_grad(model, phi, theta, horizon,
                                                                    backend="numpy"),
        "value only, numba": lambda: neg_free_energy_and_grad(model, phi, theta, horizon,
                                                              want_grad=False, backend="numba"),
        "value only, numpy": lambda: neg_free_energy_and_grad(model, phi, theta, horizon,
                                                              want_grad=False, backend="numpy"),
    }
    times = {k: [] for k in cases}
    outs = {}
    for _ in range(args.repeats):  # interleaved, so background load hits every row alike
        for name, fn in cases.items():
            t0 = time.perf_counter()
            outs[name] = fn()
            times[name].append(time.perf_counter() - t0)
    base = statistics.median(times["plain VI loop (baseline)"])
    rows = [("plain VI loop (baseline)", "-", base, "-", "-", "-")]
    for kind in ("value + gradient", "value only"):
        fast, slow = outs[f"{kind}, numba"], outs[f"{kind}, numpy"]
        diff = abs(fast.value - slow.value) / max(abs(slow.value), 1.0)
        if fast.grad is not None:
            diff = max(diff, float(np.max(np.abs(fast.grad - slow.grad)) / np.max(np.abs(slow.grad))))
        for backend, res in (("numba", fast), ("numpy", slow)):
            name = f"{kind}, {backend}"
            grad = "-" if res.grad is None else f"{np.max(np.abs(res.grad)):.3e}"
            rows.append((f"{name}, memoryless", f"{n_o * n_a:,}", statistics.median(times[name]),
                         f"{res.value:.6f}", grad, f"{diff:.1e}" if backend == "numba" else "-"))
    if args.fsc_nodes > 0:
        n = args.fsc_nodes
        phi_c = 0.1 * rng.standard_normal((n, n_o, n_a, n))
        t_c, res_c = _median_time(lambda: fsc_neg_free_energy_and_grad(
            model, phi_c, np.zeros_like(phi_c), horizon), args.repeats)
        rows.append((f"value + gradient, {n}-node controller", f"{phi_c.size:,}", t_c,
                     f"{res_c.value:.6f}", f"{np.max(np.abs(res_c.grad)):.3e}", "-"))

    print(f"{'evaluation':<40} {'parameters':>11} {'seconds':>8} {'/ VI loop':>9} {'−F(φ, θ)':>14} "
          f"{'max|∇|':>10} {'max rel. diff':>13}")
    print("-" * 111)
    for name, size, secs, value, grad, diff in rows:
        print(f"{name:<40} {size:>11} {secs:>8.3f} {secs / base:>9.2f} {value:>14} {grad:>10} "
              f"{diff:>13}")
    if args.skip_e_step:
        return
    t0 = time.perf_counter()
    est = gradient_e_step(model, theta, horizon, maxiter=args.maxiter, gtol=args.gtol,
                          ftol=args.ftol)
    wall = time.perf_counter() - t0
    print(f"\ngradient E-step from θ = 0 (uniform), T = {horizon}; stop: max|∇| ≤ {args.gtol:g}, "
          f"a round's relative gain ≤ {args.ftol:g}, or {args.maxiter} iterations")
    print(f"{'iterations':>10} {'evaluations':>11} {'wall s':>8} {'s/eval':>7} "
          f"{'T·J_T(θ)':>12} {'−F(φ^k, θ)':>12} {'gain':>10} {'max|∇|':>10} {'below start':>11}")
    print("-" * 101)
    print(f"{est.iterations:>10} {est.evaluations:>11} {wall:>8.1f} "
          f"{wall / max(est.evaluations, 1):>7.2f} {est.start_value:>12.6f} {est.value:>12.6f} "
          f"{est.value - est.start_value:>10.4g} {est.max_abs_grad:>10.3e} "
          f"{str(est.ended_below_start):>11}")
    print(f"stopped: {est.message} (converged: {est.converged})")
    marks = [k for k in (10, 25, 50, 100, 200, 300, 400, 500, 1000) if k <= est.iterations]
    print("\n−F(φ, θ) after k iterations (the gain still to come is measured from the end):")
    print(f"{'k':>6} {'−F':>14} {'to the end':>12}")
    for k in marks:
        print(f"{k:>6} {est.trace[k - 1]:>14.8f} {est.value - est.trace[k - 1]:>12.3e}")
    print("\ns/eval: wall time over the evaluations (L-BFGS-B's and the one at the warm start).")


if __name__ == "__main__":
    main()
