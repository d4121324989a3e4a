"""Sarsa(λ) episodes and steps per second on the paper grid, for a fresh and a trained agent.

    python benchmarks/bench_sarsa.py [--seed 0] [--train-episodes 30000] [--episodes 2000]

Rows: the learner (``train_episode``) and the frozen agent (``run_episode_frozen``) with the
default sampler, which reads the model's arrays directly; the same learner driving a
``SurvivalEnv`` (every draw through ``survival_em.rl.simulate``, one step per ``env.step``); and
the learner calling ``survival_em.rl.simulate``'s sampling functions one draw at a time (the
reference the default sampler equals draw for draw). "fresh" starts from Q = 0 (episodes of
about 13 steps); "trained" continues after ``--train-episodes`` episodes of training, whose
episodes are longer. A step is one survival draw (L + 1 per episode that ends in death).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from survival_em.rl.env import SurvivalEnv
from survival_em.rl.sarsa import SarsaConfig, SarsaState, init_state, run_episode_frozen, train_episode
from survival_em.worlds.grid import paper_grid


def _copy(state: SarsaState) -> SarsaState:
    return SarsaState(state.q_table.copy(), state.visits.copy())


def _time(run, n: int, min_seconds: float) -> tuple[int, int, float]:
    """Run ``run()`` (one episode) at least ``n`` times and ``min_seconds``; (episodes, steps, s)."""
    episodes = steps = 0
    start = time.perf_counter()
    while episodes < n or time.perf_counter() - start < min_seconds:
        ep = run()
        episodes += 1
        steps += ep.lifetime + ep.died
    return episodes, steps, time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--train-episodes", type=int, default=30_000,
                        help="training episodes before the 'trained' rows")
    parser.add_argument("--episodes", type=int, default=2000, help="timed episodes per row (at least)")
    parser.add_argument("--min-seconds", type=float, default=2.0, help="timed seconds per row (at least)")
    args = parser.parse_args()

    t0 = time.perf_counter()
    model = paper_grid()
    build = time.perf_counter() - t0
    config = SarsaConfig()
    fresh = init_state(model)
    t0 = time.perf_counter()
    trained = init_state(model)
    rng = np.random.default_rng(args.seed)
    for _ in range(args.train_episodes):
        train_episode(model, trained, config, rng)
    train_s = time.perf_counter() - t0
    print(f"paper grid: S = {model.n_states}, O = {model.n_observations}, built in {build:.1f} s; "
          f"{args.train_episodes} training episodes in {train_s:.1f} s (seed {args.seed})")
    print(f"config: {config}")
    print()

    rows = []
    for agent, base in (("fresh", fresh), ("trained", trained)):
        samplers = [("arrays", "arrays", 1.0), ("SurvivalEnv", None, 0.25), ("simulate", "simulate", 0.05)]
        for name, sampler, share in samplers:
            state = _copy(base)
            rng = np.random.default_rng(args.seed + 1)
            if sampler is None:
                env = SurvivalEnv(model)
                env.reset(seed=args.seed + 1)
                sampler = env
            n = max(20, int(args.episodes * share))

            def learn(state=state, rng=rng, sampler=sampler):
                return train_episode(model, state, config, rng, sampler=sampler)

            rows.append((agent, "train_episode", name, *_time(learn, n, args.min_seconds * share)))
        q = base.q_table.copy()
        rng = np.random.default_rng(args.seed + 2)
        rows.append((agent, "run_episode_frozen", "arrays",
                     *_time(lambda q=q, rng=rng: run_episode_frozen(model, q, config, rng),
                            args.episodes, args.min_seconds)))

    head = ("agent", "function", "sampler", "episodes", "steps", "seconds", "episodes/s", "steps/s",
            "mean steps/ep")
    body = [(a, f, s, str(e), str(st), f"{sec:.2f}", f"{e / sec:,.0f}", f"{st / sec:,.0f}",
             f"{st / e:.1f}") for a, f, s, e, st, sec in rows]
    widths = [max(len(h), *(len(r[i]) for r in body)) for i, h in enumerate(head)]
    for r in (head, *body):
        cells = zip(r, widths, strict=True)
        print("  ".join(v.ljust(w) if i < 3 else v.rjust(w) for i, (v, w) in enumerate(cells)))


if __name__ == "__main__":
    main()
