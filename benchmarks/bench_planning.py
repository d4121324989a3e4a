"""Optimal planning on the paper grid: survival_em against pymdptoolbox and Storm.

Run from the repository root::

    python benchmarks/bench_planning.py [--horizon 100] [--repeats 3]

On ``paper_grid()`` (196,344 states, 5 actions) with horizon T, it times

* survival_em ``value_iteration(model, horizon=T)`` (max T·J_T, reward log p) and
  ``survival_dp(model, horizon=T)`` (max log P(Ā_T | π));
* pymdptoolbox ``mdp.FiniteHorizon(P, R, 1, N=T)`` with P the A sparse (S, S)
  matrices and R = ``model.reward`` (S, A): the value-iteration analogue;
* Storm (stormpy) ``R{"reward"}max=? [C<=T]`` on the model's MDP with the
  state-action reward log p (value-iteration analogue; Storm accepts negative
  rewards for step-bounded cumulative rewards), and ``Pmin=? [F<=T "dead"]``
  (complement) and ``Pmax=? [F[T,T] !"dead"]`` (direct) on the MDP with an
  absorbing dead state (survival-DP analogues), via ``survival_em.formats.drn``.

Each method runs in a fresh subprocess that imports its libraries, builds the
model, then resets the peak RSS to the current RSS (Linux ``/proc/self/clear_refs``,
"5") and records that RSS as the baseline; the method then runs ``--repeats``
times and its peak memory is the peak RSS (``VmHWM``) minus the baseline, which
counts native allocations (Storm's C++, scipy) as well as Python ones.  Where the
reset is unavailable it falls back to ``resource.getrusage`` ``ru_maxrss`` minus
its value after the build (a lower bound, said so in the output).  (``ru_maxrss``
is not used after the reset: it keeps the RSS of the pre-exec copy of the parent.)  Times
are time.perf_counter wall times: "first" is the first call, "best" the best of
the repeats; both are whole calls from the SurvivalModel (Storm's include
building its model from the arrays, pymdptoolbox's the constructor).  Values
are start-weighted, Σ_s P(s₀=s) V₀(s) (log survival for the DP analogues), and
|Δ| is against the survival_em counterpart, as is each ratio.

pymdptoolbox's input check ``mdptoolbox.util.check`` builds a dense S×S array
and raises MemoryError here; the benchmark replaces only that function with a
no-op (and prints so).  Its FiniteHorizon returns V of shape (S, N+1) with
V[:, 0] the value with N steps to go, and policy[:, n] the action at stage n.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
try:
    import survival_em  # noqa: F401
except ImportError:  # running from a checkout that is not installed
    sys.path.insert(0, str(ROOT))

# name: (label, survival_em counterpart)
METHODS = {
    "se_vi": ("survival_em value_iteration", "se_vi"),
    "se_dp": ("survival_em survival_dp", "se_dp"),
    "mdptoolbox_fh": ("pymdptoolbox FiniteHorizon", "se_vi"),
    "storm_reward": ("Storm Rmax=? [C<=T]", "se_vi"),
    "storm_complement": ('Storm 1 - Pmin=? [F<=T "dead"]', "se_dp"),
    "storm_direct": ('Storm Pmax=? [F[T,T] !"dead"]', "se_dp"),
}
MIB = 1024.0  # VmHWM and ru_maxrss are in KiB on Linux


# -- child side --------------------------------------------------------------------------------


def _status_kib(field: str) -> int:
    """``VmRSS`` (current) or ``VmHWM`` (peak since the last reset) of this process, KiB."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    raise RuntimeError(f"no {field} in /proc/self/status")


def _maxrss_kib() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss


def _reset_peak() -> bool:
    """Reset the peak RSS to the current RSS (Linux >= 4.0); False if not possible."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
    except OSError:
        return False
    return True


def _runner(name: str, model, horizon: int):
    """A function () -> (value, state_values, W₀ or None, policy or None, solve seconds or None).

    ``state_values`` is V₀ (log W₀ for the survival methods); W₀ is the survival
    probability, given for the survival methods only.
    """
    if name == "se_vi":
        from survival_em import value_iteration

        def run():
            r = value_iteration(model, horizon=horizon)
            return r.value, r.state_values, None, np.asarray(r.policy.table), None
    elif name == "se_dp":
        from survival_em import survival_dp

        def run():
            r = survival_dp(model, horizon)
            w0 = np.exp(r.state_log_survival)
            return r.log_survival, r.state_log_survival, w0, np.asarray(r.policy.table), None
    elif name == "mdptoolbox_fh":
        import mdptoolbox.mdp
        import mdptoolbox.util

        # The only change to pymdptoolbox: its dense S×S input check is skipped.
        mdptoolbox.util.check = lambda transitions, reward: None
        print("bypassed mdptoolbox.util.check (it builds a dense S×S array: MemoryError)")

        def run():
            transitions = [model.transitions(a) for a in range(model.n_actions)]
            fh = mdptoolbox.mdp.FiniteHorizon(transitions, np.asarray(model.reward), 1, N=horizon)
            fh.run()
            v0 = fh.V[:, 0].copy()
            # policy[:, n] is stage n; transposed to (T, S) like survival_em's.
            return float(model.initial @ v0), v0, None, fh.policy.T.copy(), fh.time
    elif name == "storm_reward":
        from survival_em.verify.storm import storm_expected_log_reward

        def run():
            r = storm_expected_log_reward(model, horizon)
            return r.value, r.state_values, None, None, r.check_seconds
    elif name in ("storm_complement", "storm_direct"):
        from survival_em.verify.storm import storm_max_survival

        method = "complement" if name == "storm_complement" else "direct"

        def run():
            r = storm_max_survival(model, horizon, method=method)
            w0 = r.state_survival
            with np.errstate(divide="ignore", invalid="ignore"):
                return r.log_survival, np.log(w0), w0, None, r.check_seconds
    else:
        raise SystemExit(f"unknown method {name!r}")
    return run


def child(name: str, horizon: int, repeats: int, out: Path) -> None:
    import stormpy  # noqa: F401 - imported by every child so library loading is not counted

    from survival_em.worlds.grid import paper_grid

    model = paper_grid().fully_observed()
    run = _runner(name, model, horizon)
    exact_peak = _reset_peak()
    base = _status_kib("VmRSS") if exact_peak else _maxrss_kib()
    times, solves, result = [], [], None
    for _ in range(repeats):
        result = None  # free the previous run's output before the next run
        start = time.perf_counter()
        result = run()
        times.append(time.perf_counter() - start)
        solves.append(times[-1] if result[-1] is None else result[-1])
    value, state_values, w0, policy, _ = result
    # ru_maxrss keeps the RSS of the process image before exec (a copy of the parent),
    # which clear_refs does not reset; VmHWM is this image's own peak.
    peak = _status_kib("VmHWM") if exact_peak else _maxrss_kib()
    np.save(out / f"{name}_v.npy", state_values)
    if w0 is not None:
        np.save(out / f"{name}_w.npy", w0)
    if policy is not None:
        np.save(out / f"{name}_pi.npy", policy.astype(np.int8))
    summary = {
        "first": times[0], "best": min(times), "solve": min(solves), "peak_mib": (peak - base) / MIB,
        "exact_peak": exact_peak, "value": value, "has_policy": policy is not None,
    }
    (out / f"{name}.json").write_text(json.dumps(summary))


# -- parent side -------------------------------------------------------------------------------


def _spawn(name: str, horizon: int, repeats: int, out: Path) -> dict:
    cmd = [sys.executable, __file__, "--child", name, "--horizon", str(horizon),
           "--repeats", str(repeats), "--out", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    for line in (proc.stdout + proc.stderr).splitlines():
        if line.strip():
            print(f"  [{name}] {line}")
    if proc.returncode != 0:
        raise SystemExit(f"{name} failed with exit status {proc.returncode}")
    return json.loads((out / f"{name}.json").read_text())


def _fmt(x: float, spec: str) -> str:
    return format(x, spec) if np.isfinite(x) else str(x)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--horizon", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--child", help=argparse.SUPPRESS)
    parser.add_argument("--out", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.repeats < 1 or args.horizon < 1:
        parser.error("--horizon and --repeats must be >= 1")
    if args.child:
        child(args.child, args.horizon, args.repeats, Path(args.out))
        return

    import mdptoolbox
    import stormpy

    from survival_em.worlds.grid import paper_grid

    print(f"paper_grid(), horizon T = {args.horizon}, best of {args.repeats} runs")
    print(f"python {platform.python_version()}, numpy {np.__version__}, stormpy "
          f"{stormpy.__version__}, pymdptoolbox {getattr(mdptoolbox, '__version__', '4.0b3')}; "
          f"{len(os.sched_getaffinity(0))} CPUs on {platform.machine()}")
    print("running each method in a fresh subprocess ...")
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        res = {name: _spawn(name, args.horizon, args.repeats, out) for name in METHODS}
        values = {name: np.load(out / f"{name}_v.npy") for name in METHODS}
        survivals = {name: np.load(out / f"{name}_w.npy")
                     for name in METHODS if METHODS[name][1] == "se_dp"}
        policies = {name: np.load(out / f"{name}_pi.npy")
                    for name in METHODS if res[name]["has_policy"]}
    model = paper_grid().fully_observed()  # after the children, so that they do not start from a big parent
    print(f"model: {model}")

    header = (f"{'method':<32} {'first (s)':>9} {'best (s)':>9} {'solve (s)':>9} "
              f"{'peak MiB':>9} {'value':>20} {'|Δ value|':>9} {'max|ΔV0|':>9} {'max|ΔW0|':>9} "
              f"{'time ×':>7} {'mem ×':>7}")
    notes = []
    print()
    print(header)
    print("-" * len(header))
    for name, (label, ref) in METHODS.items():
        r, base = res[name], res[ref]
        dv = abs(r["value"] - base["value"])
        finite = np.isfinite(values[name])
        if not finite.all():
            bad = ~finite
            notes.append(
                f"{label}: log W0 is not finite on {np.count_nonzero(bad)} states, where its W0 "
                f"is {survivals[name][bad].min():.1e} .. {survivals[name][bad].max():.1e} and "
                f"survival_em's log W0 ≤ {values[ref][bad].max():.1f}; left out of max|ΔV0|")
        dv0 = float(np.max(np.abs(values[name][finite] - values[ref][finite])))
        dw0 = (float(np.max(np.abs(survivals[name] - survivals[ref])))
               if ref == "se_dp" else float("nan"))
        mem_ratio = r["peak_mib"] / base["peak_mib"] if base["peak_mib"] > 0 else float("nan")
        print(f"{label:<32} {r['first']:>9.3f} {r['best']:>9.3f} {r['solve']:>9.3f} "
              f"{r['peak_mib']:>9.1f} {r['value']:>20.16f} {dv:>9.2e} {_fmt(dv0, '9.2e'):>9} "
              f"{_fmt(dw0, '9.2e') if ref == 'se_dp' else '-':>9} "
              f"{r['best'] / base['best']:>7.2f} {_fmt(mem_ratio, '7.2f'):>7}")
    print()
    for note in notes:
        print("note:", note)
    print("value: Σ_s P(s0=s) V0(s) for the value-iteration analogues (vs value_iteration), the "
          "log survival for the survival analogues (vs survival_dp).")
    print("max|ΔV0|: on the value scale (log W0 for the survival analogues), over the states "
          "where it is finite; max|ΔW0|: on the probability scale W0, over all states.")
    print("solve: the solver's own part (Storm: model_checking; pymdptoolbox: run()); time × and "
          "mem ×: best time and peak memory over the survival_em counterpart's.")
    if not all(r["exact_peak"] for r in res.values()):
        print("note: /proc/self/clear_refs unavailable; peak MiB is a lower bound "
              "(ru_maxrss after the model build as baseline)")
    vi, fh = policies.get("se_vi"), policies.get("mdptoolbox_fh")
    if vi is not None and fh is not None:
        same = vi == fh
        print(f"policies, survival_em value_iteration vs pymdptoolbox FiniteHorizon: "
              f"{'identical' if same.all() else 'differ'} on {same.mean():.6%} of the "
              f"{same.size} (t, s) entries ({same.size - same.sum()} differ)")
        if not same.all():
            _explain_policy_differences(model, args.horizon, vi, fh)


def _explain_policy_differences(model, horizon: int, vi, fh) -> None:
    """Whether the differing actions are ties of survival_em's Q-values within 1e-12."""
    from survival_em.core.backups import q_values

    v = np.zeros(model.n_states)
    worst = 0.0
    for t in range(horizon - 1, -1, -1):
        q = q_values(model, v)
        rows = np.flatnonzero(vi[t] != fh[t])
        if rows.size:
            gap = np.abs(q[rows, vi[t, rows]] - q[rows, fh[t, rows]])
            worst = max(worst, float(gap.max()))
        v = np.take_along_axis(q, vi[t][:, None].astype(np.intp), axis=1)[:, 0]
    verdict = "ties up to rounding" if worst <= 1e-12 else "NOT ties"
    print(f"  where they differ, survival_em's Q-values of the two actions differ by at most "
          f"{worst:.2e}: {verdict}")


if __name__ == "__main__":
    main()
