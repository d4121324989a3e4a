"""``python -m survival_em.verify --model X`` on small user models: wall time per run.

    python benchmarks/bench_verify_model.py [--repeats 3]

Each row runs the command line in a fresh interpreter (so the import time counts, as for a
user) on: a 5-state random model saved as ``.npz`` (default options: the rows about the model
only), the same with ``--self-check``, and the public ``tiger.95.POMDP`` of tests/data. Best
and median of ``--repeats`` runs; the issue's goal is under 5 s for the first row.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _time(argv: list[str]) -> float:
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "survival_em.verify", *argv, "--quiet"],
                          capture_output=True, text=True, cwd=ROOT)
    elapsed = time.perf_counter() - start
    if proc.returncode != 0:
        raise SystemExit(f"verify {argv} exited {proc.returncode}:\n{proc.stdout}{proc.stderr}")
    return elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    from survival_em.formats.npz import save_model
    from survival_em.worlds.random_models import random_model

    with tempfile.TemporaryDirectory() as tmp:
        five = str(save_model(random_model(1, 5, 3), Path(tmp) / "five.npz"))
        rows = [("5-state .npz, default", ["--model", five]),
                ("5-state .npz, --self-check", ["--model", five, "--self-check"]),
                ("tiger.95.POMDP, default", ["--model", str(ROOT / "tests/data/tiger.95.POMDP")])]
        times = {name: [] for name, _ in rows}
        for _ in range(args.repeats):
            for name, argv in rows:          # interleaved, so load changes hit every row
                times[name].append(_time(argv))
    print(f"{'run':<30} {'best s':>8} {'median s':>9}")
    for name, ts in times.items():
        print(f"{name:<30} {min(ts):>8.2f} {statistics.median(ts):>9.2f}")


if __name__ == "__main__":
    main()
