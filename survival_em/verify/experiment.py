"""Rows X1–X5: the paper's experiment (§III, Figs. 4–5, the sentences of l. 261), scored exactly.

The paper trains tabular Sarsa(λ) on the grid (α = 0.1, γ = 0.95, λ = 0.1, ε = 0.01), freezes
it every 1000 episodes and reports the median lifetime (Fig. 4), the battery at death and the
medians of A and B eaten (Fig. 5), beside a uniformly random agent. These rows re-run that
experiment *briefly* with a fixed seed (:data:`X_SEED`, checkpoints :data:`X_CHECKPOINTS`
episodes: about 85,000 training steps, a few seconds) and score every frozen ε-greedy policy
exactly over the horizon :data:`X_HORIZON`, with the optimal policies (survival DP and the
γ = 0.95 discounted value iteration the agent's return targets) beside it.

Each row carries

* ``values``: the exact numbers the paper's sentence rests on;
* ``verdict``: whether the sentence, read as the row's statement says, holds on those numbers
  (the paper's sentences are empirical: a verdict is reported, it does not fail the row);
* a residual that *can* fail: the numbers come from three code paths that must agree —
  S(t) from the forward filter (:func:`~survival_em.mdp.inference.evaluate`), S(T), the
  battery at death and the counts from the absorbing lifetime chain
  (:func:`~survival_em.rl.lifetime.grid_lifetime_stats`, whose death and survival masses
  must add up to 1), and a seeded Monte Carlo estimate Ŝ(t) of the same policy
  (:func:`~survival_em.rl.simulate.simulate_lifetimes`) that must lie in its
  Dvoretzky–Kiefer–Wolfowitz band (α = :data:`MC_ALPHA`). The residual is the largest of
  |log S_filter(T) − log S_chain(T)| / max(1, |log S(T)|), |P(L < T) + S(T) − 1| and the
  excess of sup_t |Ŝ(t) − S(t)| over the band.

The short run is the experiment's opening (the paper's figures run far longer); a longer run
of the same rows, under each reading of the spec, is ``python -m survival_em.verify.experiment``.
"""

from __future__ import annotations

import math
import time
from typing import NamedTuple

import numpy as np

from survival_em.core.errors import PolicyError
from survival_em.core.model import SurvivalModel
from survival_em.core.policy import as_policy, deterministic_policy, state_policy_at, uniform_policy
from survival_em.mdp.inference import forward_messages
from survival_em.mdp.planning import survival_dp, value_iteration
from survival_em.rl.lifetime import grid_lifetime_stats
from survival_em.rl.sarsa import SarsaConfig, init_state, train_episode
from survival_em.rl.scoring import q_table_policy
from survival_em.rl.simulate import dkw_band, simulate_lifetimes
from survival_em.verify.checks import CheckResult

__all__ = ["X_HORIZON", "X_SEED", "X_CHECKPOINTS", "PolicyScore", "ExperimentRun",
           "score_policy_exact", "experiment_run", "experiment_rows", "is_paper_grid"]

#: Horizon T of the exact scoring (≥ 26 for P(L ≥ 26); the learned medians stay below it).
X_HORIZON = 30
#: Seed of the Sarsa(λ) run (training stream) and of the Monte Carlo estimates.
X_SEED = 0
#: Training episodes at which the agent is frozen and scored.
X_CHECKPOINTS = (2000, 10000)
#: Monte Carlo episodes per scored policy, and the DKW band's level.
MC_EPISODES = 2000
MC_ALPHA = 1e-6
#: Tolerance of the exact cross-checks.
X_TOL = 1e-10
#: The discount of the paper's agent, and the tolerance of its value iteration.
GAMMA = 0.95
DVI_TOL = 1e-6
#: "near 60": the target of the paper's sentence; a mean holds as near when within one sd.
BATTERY_TARGET = 60.0

#: What the X rows compare (the JSON's ``method``).
METHOD = ("S(t): forward filter (mdp.inference.evaluate); S(T), battery at death, counts: "
          "absorbing lifetime chain (rl.lifetime.grid_lifetime_stats); Ŝ(t): seeded Monte Carlo "
          "(rl.simulate.simulate_lifetimes) in its DKW band")


class PolicyScore(NamedTuple):
    """One policy of the experiment, scored exactly over T (and by Monte Carlo).

    From one forward pass (:func:`~survival_em.mdp.inference.forward_messages`: the filter
    fₜ and S(t), so αₜ = S(t)·fₜ = P(sₜ, A₁ = … = Aₜ = 1) and, with δₜ(s) = Σ_a πₜ(a|s)(1 − p(s,a)),
    P(L = t, s_L = s) = αₜ(s)δₜ(s)):

    name: which policy. survival_curve: S(t), t = 0 .. T.
    median_lifetime: min{m : S(m+1) ≤ 1/2} (None when S(T) > 1/2: the median is ≥ T).
    death_probability: P(L < T) = Σ_{t<T} Σ_s αₜδₜ (with S(T) it adds up to 1).
    battery_mean, battery_std: E(s_L) given L < T.
    expected_a, expected_b: E[N_A], E[N_B] = Σ_{t=1}^{T} Σ_s αₜ(s) 1[c(s) = 2 (3)].
    chain: the same numbers from the absorbing lifetime chain
        (:func:`~survival_em.rl.lifetime.grid_lifetime_stats`, a separate implementation in
        linear space) as a dict, with P(N_A = 0), P(N_B = 0); None when not run.
    mc_sup, mc_band: sup_t |Ŝ(t) − S(t)| and the DKW half-width (None without Monte Carlo).
    """

    name: str
    survival_curve: np.ndarray
    median_lifetime: int | None
    death_probability: float
    battery_mean: float
    battery_std: float
    expected_a: float
    expected_b: float
    chain: dict | None = None
    mc_sup: float | None = None
    mc_band: float | None = None

    @property
    def median_b_is_zero(self) -> bool:
        """P(N_B = 0) ≥ 1/2: exactly from the chain, else by Markov, P(N_B ≥ 1) ≤ E[N_B] ≤ 1/2."""
        if self.chain is not None:
            return bool(self.chain["p_no_b"] >= 0.5)
        return bool(self.expected_b <= 0.5)

    def residual(self) -> float:
        """The largest disagreement between the code paths (see the module docstring)."""
        out = abs(self.death_probability + self.survival_curve[-1] - 1.0)
        if self.chain is not None:
            c = self.chain
            s_t = float(self.survival_curve[-1])
            out = max(out, abs(c["alive"] - s_t) / max(s_t, 1e-300) if s_t > 0 else c["alive"],
                      abs(c["death"] - self.death_probability),
                      *(abs(c[k] - v) / max(1.0, abs(v)) for k, v in (
                          ("battery_mean", self.battery_mean), ("battery_std", self.battery_std),
                          ("expected_a", self.expected_a), ("expected_b", self.expected_b))))
        if self.mc_sup is not None:
            out = max(out, self.mc_sup - self.mc_band)
        return float(out) if not math.isnan(out) else math.inf


class ExperimentRun(NamedTuple):
    """The scored experiment (:func:`experiment_run`)."""

    horizon: int
    seed: int
    checkpoints: tuple
    random: PolicyScore
    learned: tuple
    optimal: tuple
    seconds: dict


def is_paper_grid(model: SurvivalModel) -> bool:
    """Whether ``model`` was built by :func:`~survival_em.worlds.grid.paper_grid`."""
    return model.metadata.get("builder") == "paper_grid"


def _forward_stats(model: SurvivalModel, policy, horizon: int) -> dict:
    """S(t), the median, P(L < T), the battery at death and E[N_A], E[N_B] from one forward pass."""
    pol = as_policy(model, policy)
    fm = forward_messages(model, pol, horizon)
    labels = model.state_labels
    log_curve = fm.log_survival_curve
    curve = np.exp(log_curve)
    p = model.survival if model.survival.ndim == 2 else model.survival[:, None]
    is_a, is_b = labels["c"] == 2, labels["c"] == 3
    death_by_e = np.zeros(int(labels["E"].max()) + 1)
    exp_a = exp_b = death = 0.0
    death_rate = None  # Σ_a π_t(a|s)(1 − p(s, a)): once for a stationary policy
    for t in range(horizon + 1):
        alpha = np.exp(fm.log_filtered[t] + log_curve[t])
        if t >= 1:
            exp_a += float(alpha[is_a].sum())
            exp_b += float(alpha[is_b].sum())
        if t < horizon:
            if death_rate is None or pol.time_varying:
                probs = state_policy_at(model, pol, t)
                death_rate = np.einsum("sa,sa->s", probs, 1.0 - np.broadcast_to(p, probs.shape))
            dying = alpha * death_rate
            death += float(dying.sum())
            death_by_e += np.bincount(labels["E"], weights=dying, minlength=death_by_e.size)
    pmf = death_by_e / death if death > 0 else death_by_e
    levels = np.arange(pmf.size, dtype=np.float64)
    mean = float(pmf @ levels) if death > 0 else math.nan
    std = math.sqrt(float(pmf @ (levels - mean) ** 2)) if death > 0 else math.nan
    below = np.flatnonzero(curve[1:] <= 0.5)
    return dict(survival_curve=curve, median_lifetime=int(below[0]) if below.size else None,
                death_probability=death, battery_mean=mean, battery_std=std,
                expected_a=exp_a, expected_b=exp_b)


def score_policy_exact(model: SurvivalModel, policy, horizon: int, name: str, *,
                       chain: bool = False, mc_rng: np.random.Generator | None = None,
                       mc_episodes: int = MC_EPISODES) -> PolicyScore:
    """Score one policy: one forward pass, the lifetime chain (``chain``) and Monte Carlo
    (``mc_rng``)."""
    fields = _forward_stats(model, policy, horizon)
    if chain:
        life = grid_lifetime_stats(model, policy, horizon, max_count=1, progress=False)  # verify's stage
        fields["chain"] = dict(alive=life.alive_probability, death=life.death_probability,
                               battery_mean=life.battery_at_death_mean,
                               battery_std=life.battery_at_death_std,
                               expected_a=life.eaten_a.expected, expected_b=life.eaten_b.expected,
                               p_no_a=float(life.eaten_a.pmf[0]), p_no_b=float(life.eaten_b.pmf[0]))
    if mc_rng is not None:
        sim = simulate_lifetimes(model, policy, horizon, mc_episodes, mc_rng)
        fields.update(mc_sup=float(np.max(np.abs(sim.survival_curve - fields["survival_curve"]))),
                      mc_band=dkw_band(mc_episodes, MC_ALPHA))
    return PolicyScore(name, **fields)


def experiment_run(model: SurvivalModel, *, horizon: int = X_HORIZON, seed: int = X_SEED,
                   checkpoints=X_CHECKPOINTS, config: SarsaConfig | None = None,
                   mc_episodes: int = MC_EPISODES, discounted: bool = False,
                   chain_all: bool = False, dp_policy=None) -> ExperimentRun:
    """Train Sarsa(λ) (the paper's parameters) with ``seed``, freeze it at ``checkpoints`` and
    score each frozen policy, the uniform agent and the optimal policies exactly.

    The lifetime chain runs on the last checkpoint (on every policy with ``chain_all``); the
    optimal policies are the survival DP's and, with ``discounted``, the γ = ``config.gamma``
    value iteration's (a solve of about 200 sweeps on the paper grid, left to the long run).
    ``dp_policy``: the survival DP's policy over ``horizon`` when the caller has it (the last
    ``horizon`` steps of a longer horizon's DP policy are that policy: :func:`dp_tail`).
    """
    config = SarsaConfig() if config is None else config
    seconds = {}
    mc_rngs = iter([np.random.default_rng(s) for s in
                    np.random.SeedSequence([seed, 11]).spawn(len(checkpoints) + 3)])
    t0 = time.perf_counter()
    random = score_policy_exact(model, uniform_policy(model), horizon, "random",
                                chain=chain_all, mc_rng=next(mc_rngs), mc_episodes=mc_episodes)
    seconds["random"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    state = init_state(model)
    rng = np.random.default_rng(seed)
    frozen, done = [], 0
    for stop in checkpoints:
        for _ in range(done, stop):
            train_episode(model, state, config, rng)
        done = stop
        frozen.append(state.q_table.copy())
    seconds["train"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    learned = tuple(
        score_policy_exact(model, q_table_policy(model, q, config.epsilon), horizon,
                           f"Sarsa after {n} episodes", mc_rng=next(mc_rngs),
                           mc_episodes=mc_episodes, chain=chain_all or k == len(frozen) - 1)
        for k, (n, q) in enumerate(zip(checkpoints, frozen, strict=True)))
    seconds["learned"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    if dp_policy is None:
        dp_policy = survival_dp(model.fully_observed(), horizon).policy
    optimal = [score_policy_exact(model, dp_policy, horizon,
                                  "survival DP", chain=chain_all, mc_rng=next(mc_rngs),
                                  mc_episodes=mc_episodes)]
    seconds["dp"] = time.perf_counter() - t0
    if discounted:
        t0 = time.perf_counter()
        dvi = value_iteration(model.fully_observed(), discount=config.gamma, tol=DVI_TOL)
        optimal.append(score_policy_exact(model, dvi.policy, horizon, f"γ = {config.gamma} VI",
                                          chain=chain_all, mc_rng=next(mc_rngs),
                                          mc_episodes=mc_episodes))
        seconds["dvi"] = time.perf_counter() - t0
    return ExperimentRun(horizon, seed, tuple(checkpoints), random, learned, tuple(optimal),
                         seconds)


def dp_tail(model: SurvivalModel, policy, horizon: int):
    """The last ``horizon`` steps of a time-varying deterministic DP policy over T ≥ horizon.

    The survival DP runs backwards from log W_T = 0, so its step t of a T-step run is the same
    computation as step t − (T − horizon) of a ``horizon``-step run: the tail *is* the
    ``horizon``-step DP's policy (tests/verify/test_experiment.py checks it bitwise).
    """
    table = np.asarray(policy.table)
    if not policy.time_varying or table.ndim != 2 or table.shape[0] < horizon:
        raise PolicyError(f"`policy` is not a deterministic time-varying policy over at least "
                         f"`horizon` = {horizon} steps (table shape {table.shape})")
    return deterministic_policy(model, table[table.shape[0] - horizon:])


def _row(id_, statement, scores, values, verdict, holds) -> CheckResult:
    residual = max(s.residual() for s in scores)
    detail = {"values": values, "verdict": verdict, "holds": bool(holds)}
    return CheckResult(id_, f"{statement} [{verdict}]", residual, X_TOL, bool(residual <= X_TOL),
                       False, detail, "comparison", METHOD)


def _r(x, digits=6):
    return None if x is None or (isinstance(x, float) and math.isnan(x)) else round(float(x), digits)


def experiment_rows(run: ExperimentRun) -> list[CheckResult]:
    """X1–X5 from a scored experiment (a pure function of ``run``)."""
    t = run.horizon
    rnd, learned, last = run.random, run.learned, run.learned[-1]
    dp = run.optimal[0]
    s26 = float(rnd.survival_curve[26]) if t >= 26 else None
    x1_holds = rnd.median_lifetime is not None and rnd.median_lifetime <= 25
    out = [_row(
        "X1", "random agent 'cannot stay alive longer than 25' (the median of Fig. 4's dashed line)",
        [rnd], {"median_lifetime": rnd.median_lifetime, "P(L>=26)": s26,
                "mean_lifetime_to_T": float(rnd.survival_curve[1:].sum()), "horizon": t},
        (f"median {rnd.median_lifetime} ≤ 25: holds; not a bound, P(L ≥ 26) = {s26:.3g}"
         if s26 is not None else f"median {rnd.median_lifetime} ≤ 25: holds")
        if x1_holds else f"median {rnd.median_lifetime}: does not hold", x1_holds)]
    medians = [s.median_lifetime for s in learned]
    # None: S(T) > 1/2, the median is ≥ T (compared as T; shown as "≥T").
    as_int = [t if m is None else m for m in medians]
    shown = [f"≥{t}" if m is None else m for m in medians]
    grows = all(b >= a for a, b in zip(as_int, as_int[1:], strict=False)) and as_int[-1] > as_int[0]
    out.append(_row(
        "X2", f"the learned agent's median lifetime grows with training (Sarsa(λ), seed {run.seed})",
        learned, {"episodes": list(run.checkpoints), "median_lifetime": shown,
                  "random_median": rnd.median_lifetime,
                  "dp_median": dp.median_lifetime, "horizon": t},
        f"medians {shown}: " + ("holds" if grows else "does not hold"), grows))
    near = {}
    for s in (last, *run.optimal):
        near[s.name] = {"mean": _r(s.battery_mean, 4), "sd": _r(s.battery_std, 4),
                        "P(L<T)": _r(s.death_probability, 10),
                        "near_60": bool(abs(s.battery_mean - BATTERY_TARGET) <= s.battery_std)}
    x3_holds = near[last.name]["near_60"]
    out.append(_row(
        "X3", "battery at death 'around the desired level (E = 60)': |mean − 60| ≤ sd",
        [last, *run.optimal], near,
        f"learned {last.battery_mean:.1f} ± {last.battery_std:.1f}, DP {dp.battery_mean:.1f} "
        f"± {dp.battery_std:.1f}: " + ("holds" if x3_holds else "does not hold"), x3_holds))
    eaten_a = [s.expected_a for s in learned]
    x4 = all(b > a for a, b in zip(eaten_a, eaten_a[1:], strict=False))
    out.append(_row(
        "X4", "the amount of A eaten increases with training (exact E[N_A] per checkpoint)",
        learned, {"episodes": list(run.checkpoints), "expected_a": [_r(x, 8) for x in eaten_a],
                  "dp_expected_a": _r(dp.expected_a, 8)},
        f"E[N_A] {', '.join(f'{x:.3g}' for x in eaten_a)}: " + ("holds" if x4 else "does not hold"),
        x4))
    median_zero = all(s.median_b_is_zero for s in learned)
    eb = [s.expected_b for s in learned]
    literal_zero = all(x == 0 for x in eb)
    verdict = ("holds" if literal_zero else
               "holds for the median (P(N_B = 0) ≥ 1/2 at every checkpoint), not literally: "
               f"E[N_B] = {', '.join(f'{x:.3g}' for x in eb)} > 0" if median_zero
               else "does not hold")
    out.append(_row(
        "X5", "B eaten 'is always zero' (the median of Fig. 5; exact E[N_B] and P(N_B = 0))",
        learned, {"episodes": list(run.checkpoints), "expected_b": [_r(x, 8) for x in eb],
                  "median_b_is_0": [s.median_b_is_zero for s in learned],
                  "P(N_B=0)_last": _r(last.chain["p_no_b"], 8) if last.chain else None,
                  "dp_expected_b": _r(dp.expected_b, 10)},
        verdict, median_zero))
    return out


#: The readings of the spec's ambiguous sentences (``paper_grid`` keywords; errata E5).
READINGS = tuple({"decay_reading": d, "poison_reading": p}
                 for d in ("units", "percent") for p in ("one-step", "sticky"))


def readings_report(horizon: int = X_HORIZON, checkpoints=X_CHECKPOINTS, seed: int = X_SEED,
                    discounted: bool = True, readings=READINGS) -> list[dict]:
    """X1–X5 under each reading of the paper grid (the long run: with the γ-VI policy)."""
    from survival_em.worlds.grid import paper_grid

    out = []
    for reading in readings:
        model = paper_grid(**reading)
        run = experiment_run(model, horizon=horizon, checkpoints=checkpoints, seed=seed,
                             discounted=discounted)
        out.append({"reading": reading,
                    "rows": [{"id": r.id, "passed": r.passed, "residual": r.residual,
                              **r.detail} for r in experiment_rows(run)],
                    "dvi_log_survival": float(np.log(run.optimal[-1].survival_curve[-1])),
                    "dp_log_survival": float(np.log(run.optimal[0].survival_curve[-1])),
                    "seconds": run.seconds})
    return out


def main(argv=None) -> int:
    """``python -m survival_em.verify.experiment [--json PATH]``: X1–X5 under every reading."""
    import argparse
    import json

    parser = argparse.ArgumentParser(prog="python -m survival_em.verify.experiment",
                                     description=main.__doc__)
    parser.add_argument("--json", help="write the report here")
    parser.add_argument("--no-discounted", action="store_true",
                        help="leave out the γ-VI policy (a solve of ~200 sweeps per reading)")
    args = parser.parse_args(argv)
    report = []
    for reading in READINGS[1:] + READINGS[:1]:  # the spec's reading (verify's default) last
        entry = readings_report(discounted=not args.no_discounted, readings=(reading,))[0]
        report.append(entry)
        print(entry["reading"], f"log P(Ā_T): DP {entry['dp_log_survival']:.6g}, "
                                f"last policy scored {entry['dvi_log_survival']:.6g}", flush=True)
        for row in entry["rows"]:
            print(f"  {row['id']} {'pass' if row['passed'] else 'FAIL'} {row['verdict']}",
                  json.dumps(row["values"], default=float), flush=True)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(report, fh, indent=1, default=float)
    return 0 if all(r["passed"] for e in report for r in e["rows"]) else 1


if __name__ == "__main__":  # pragma: no cover
    from survival_em.core.resources import huge_pages_off

    huge_pages_off()
    raise SystemExit(main())
