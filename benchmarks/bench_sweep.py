"""Throughput of ``sweep claims`` (models per second) on a LocalCluster of 1 and of 2 workers.

    python benchmarks/bench_sweep.py [--models random:0-1999:3,2] [--horizon 2] [--iterations 6]
                                     [--rounds 2]

Each round runs the same sweep on 1 worker, then on 2 (alternating, so both see the same load),
each on a fresh LocalCluster; the time is that of ``run_sweep`` after the cluster is up (submit
to the last result written), and the cluster start is reported apart. The CSVs of every run are
compared: the same sweep must give the same file.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from survival_em.sweep.engine import connect, run_sweep
from survival_em.sweep.tasks import claims_sweep


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", default="random:0-1999:3,2")
    ap.add_argument("--horizon", type=int, default=2)
    ap.add_argument("--iterations", type=int, default=6)
    ap.add_argument("--claims", default="C9,C11")
    ap.add_argument("--rounds", type=int, default=2)
    args = ap.parse_args(argv)
    spec = claims_sweep(args.models, args.horizon, args.iterations, args.claims)
    csvs = set()
    print(f"{args.models} T={args.horizon} K={args.iterations} claims={args.claims}")
    print(f"{'round':>5} {'workers':>7} {'start s':>8} {'sweep s':>8} {'models/s':>9}")
    with tempfile.TemporaryDirectory() as tmp:
        for rnd in range(args.rounds):
            for workers in (1, 2):
                t0 = time.perf_counter()
                with connect(workers=workers) as client:
                    client.wait_for_workers(workers)
                    start = time.perf_counter() - t0
                    out = Path(tmp) / f"{rnd}-{workers}"
                    res = run_sweep(spec, out, client=client, plot=False, progress=False)
                csvs.add((out / "results.csv").read_text())
                print(f"{rnd:>5} {workers:>7} {start:>8.1f} {res.seconds:>8.1f} "
                      f"{res.computed / res.seconds:>9.1f}", flush=True)
    print("same CSV in every run:", len(csvs) == 1)


if __name__ == "__main__":
    main()
