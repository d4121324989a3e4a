"""Environment steps per second: SurvivalEnv against Gymnasium's own FrozenLake-v1.

    python benchmarks/bench_env.py [--steps 200000] [--repeats 3] [--seed 0]

Every row runs the same loop on one core: ``--steps`` calls of ``env.step`` with
seeded uniformly random actions (drawn beforehand, as Python ints, so the action
source costs the same everywhere), calling ``env.reset()`` on termination or
truncation; the time includes those resets. Best of ``--repeats`` runs (seeds
``seed + r``), the rows interleaved. Rows:

* SurvivalEnv on the paper grid (196,344 states), index and tuple observations,
  constructed directly (no wrappers), and through ``gymnasium.make`` (TimeLimit,
  OrderEnforcing, PassiveEnvChecker);
* SurvivalEnv on a 16-state random POMDP (``random_model(0, 16, 4, 16)``), direct;
* FrozenLake-v1 (4x4, slippery: 16 states, 4 actions) through ``gymnasium.make``
  and its unwrapped env.

* SurvivalVectorEnv (``survival_em.rl.vector_env``) over ``--num-envs`` copies of the paper
  grid: ``--steps // num_envs`` batched steps of seeded random actions, counted as
  ``num_envs`` environment steps each (autoreset included).

The ratio columns divide by FrozenLake's steps/s (made, and unwrapped).
"""

from __future__ import annotations

import argparse
import platform
import time

import gymnasium
import numpy as np

import survival_em.rl.env as senv
from survival_em.rl.vector_env import SurvivalVectorEnv
from survival_em.worlds.random_models import random_model


def steps_per_second(env, n_steps: int, seed: int) -> tuple[float, float]:
    """Steps/s of one run of ``n_steps`` seeded random actions, and its mean episode length."""
    actions = np.random.default_rng(seed).integers(env.action_space.n, size=n_steps).tolist()
    env.reset(seed=seed)
    episodes = 1
    t0 = time.perf_counter()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            env.reset()
            episodes += 1
    return n_steps / (time.perf_counter() - t0), n_steps / episodes


def vector_steps_per_second(env, n_steps: int, seed: int) -> tuple[float, float]:
    """Environment steps/s of ``n_steps // num_envs`` batched steps, and the mean episode length."""
    n = env.num_envs
    batches = max(1, n_steps // n)
    actions = np.random.default_rng(seed).integers(env.single_action_space.n, size=(batches, n))
    env.reset(seed=seed)
    episodes = n
    t0 = time.perf_counter()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(a)
        episodes += int(np.count_nonzero(terminated | truncated))
    return batches * n / (time.perf_counter() - t0), batches * n / episodes


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=200_000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--num-envs", type=int, default=256)
    args = parser.parse_args(argv)

    t0 = time.perf_counter()
    grid_env = gymnasium.make(senv.PAPER_GRID_ID)  # builds and caches paper_grid()
    build = time.perf_counter() - t0
    grid = grid_env.unwrapped.model
    small = random_model(0, 16, 4, 16)
    frozen = gymnasium.make("FrozenLake-v1", is_slippery=True)
    cases = [
        ("FrozenLake-v1, gymnasium.make", frozen),
        ("FrozenLake-v1, unwrapped", frozen.unwrapped),
        ("SurvivalEnv paper grid, index obs", senv.SurvivalEnv(grid)),
        ("SurvivalEnv paper grid, tuple obs", senv.SurvivalEnv(grid, observation="tuple")),
        ("PaperGrid-v0, gymnasium.make (index)", grid_env),
        ("SurvivalEnv 16-state random POMDP", senv.SurvivalEnv(small)),
    ]
    cases.append((f"SurvivalVectorEnv paper grid, N = {args.num_envs}",
                  SurvivalVectorEnv(grid, args.num_envs)))

    def run(env, n_steps, seed):
        fn = vector_steps_per_second if isinstance(env, SurvivalVectorEnv) else steps_per_second
        return fn(env, n_steps, seed)

    for _, env in cases:  # warm the model's cached samplers outside the timing
        run(env, 1000, args.seed)
    best = [(0.0, 0.0)] * len(cases)
    for r in range(args.repeats):  # interleaved, so background load hits every row alike
        for i, (_, env) in enumerate(cases):
            best[i] = max(best[i], run(env, args.steps, args.seed + r))
    results = [(name, *b) for (name, _), b in zip(cases, best, strict=True)]
    made, raw = results[0][1], results[1][1]

    print(f"gymnasium {gymnasium.__version__}, numpy {np.__version__}, Python "
          f"{platform.python_version()}, {platform.processor() or platform.machine()}")
    print(f"{args.steps:,} steps, random actions, best of {args.repeats}; "
          f"paper_grid() build + env via gymnasium.make: {build:.2f} s\n")
    header = (f"{'environment':<40} {'steps/s':>10} {'mean ep. len':>12} "
              f"{'/ FrozenLake make':>17} {'/ FrozenLake raw':>16}")
    print(header)
    print("-" * len(header))
    for name, rate, ep_len in results:
        print(f"{name:<40} {rate:>10,.0f} {ep_len:>12.1f} {rate / made:>17.2f} {rate / raw:>16.2f}")


if __name__ == "__main__":
    main()
