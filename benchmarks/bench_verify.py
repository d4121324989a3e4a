"""The default ``python -m survival_em.verify`` run (the paper grid, T = 50): seconds per stage.

    python benchmarks/bench_verify.py [--baseline DIR] [--repeats 1] [-- verify options]

Runs the command line with ``--timings --json`` in a fresh interpreter (imports and numba's
cached kernels load as for a user), and prints each stage's wall and CPU seconds and the rows
it produced, the whole run's wall and CPU seconds and its peak RSS. ``--baseline DIR``: a
source tree of another version (e.g. ``git archive <commit> | tar -x -C DIR``; it needs the
``--timings`` option) run in the same loop, interleaved, so that the machine's load hits both;
the table then sets the two side by side (medians over ``--repeats``). On a shared machine
give the load (``uptime``) with the numbers: the CPU seconds move less than the wall seconds.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _run(tree: Path, extra: list[str]) -> dict:
    """One run of the CLI in ``tree``: its timings, wall seconds, CPU seconds, peak RSS."""
    with tempfile.TemporaryDirectory() as tmp:
        report, log = Path(tmp) / "r.json", Path(tmp) / "log.txt"
        env = dict(os.environ, PYTHONPATH=str(tree))
        start = time.perf_counter()
        with open(log, "w") as fh:
            proc = subprocess.Popen([sys.executable, "-m", "survival_em.verify", "--quiet",
                                     "--timings", "--json", str(report), *extra],
                                    cwd=tree, env=env, stdout=fh, stderr=subprocess.STDOUT)
            _, status, usage = os.wait4(proc.pid, 0)  # this child's own CPU time and peak RSS
        wall = time.perf_counter() - start
        code = os.waitstatus_to_exitcode(status)
        if code != 0:
            raise SystemExit(f"{tree}: verify exited {code}:\n{log.read_text()}")
        data = json.loads(report.read_text())
    return {"stages": {s["stage"]: s for s in data["timings"]}, "wall": wall,
            "cpu": usage.ru_utime + usage.ru_stime, "rss_gib": usage.ru_maxrss / 2**20,
            "rows": len(data["checks"]), "failed": sum(not c["passed"] for c in data["checks"])}


def _median(runs: list[dict], stage: str, key: str) -> float | None:
    vals = [r["stages"][stage][key] for r in runs if stage in r["stages"]]
    return statistics.median(vals) if vals else None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", type=Path, help="another source tree, run side by side")
    parser.add_argument("--repeats", type=int, default=1)
    args, extra = parser.parse_known_args()
    extra = [a for a in extra if a != "--"]
    trees = {"this": ROOT} | ({"baseline": args.baseline.resolve()} if args.baseline else {})
    runs: dict[str, list[dict]] = {name: [] for name in trees}
    print(f"load before: {os.getloadavg()[0]:.2f} (1 min), {os.cpu_count()} CPUs", flush=True)
    for _ in range(args.repeats):
        for name, tree in reversed(trees.items()):  # interleaved, so load changes hit both
            runs[name].append(_run(tree, extra))
    print(f"load after: {os.getloadavg()[0]:.2f} (1 min)")
    stages = list(dict.fromkeys(s for name in reversed(trees) for r in runs[name]
                                for s in r["stages"]))
    cols = list(trees)
    head = "".join(f" {c + ' wall':>14} {c + ' CPU':>13}" for c in cols)
    width = max(len(s) for s in stages)
    print(f"{'stage':<{width}}  {'rows':<16}{head}")
    print("-" * (width + 18 + 28 * len(cols)))

    def fmt(x):
        return f"{'-':>14}" if x is None else f"{x:>14.2f}"

    for stage in sorted(stages, key=lambda s: -max(_median(runs[c], s, "wall_s") or 0 for c in cols)):
        rows = next(" ".join(r["stages"][stage]["rows"]) or "(shared)" for c in cols
                    for r in runs[c] if stage in r["stages"])
        vals = "".join(f"{fmt(_median(runs[c], stage, 'wall_s'))}{fmt(_median(runs[c], stage, 'cpu_s'))[1:]}"
                       for c in cols)
        print(f"{stage:<{width}}  {rows[:16]:<16}{vals}")
    vals = "".join(f"{statistics.median(r['wall'] for r in runs[c]):>14.2f}"
                   f"{statistics.median(r['cpu'] for r in runs[c]):>13.2f}" for c in cols)
    print(f"{'whole run (fresh interpreter)':<{width}}  {'':<16}{vals}")
    for c in cols:
        r = runs[c][-1]
        rss = max(x["rss_gib"] for x in runs[c])
        print(f"{c}: {r['rows']} rows, {r['failed']} failed, peak RSS {rss:.2f} GiB")


if __name__ == "__main__":
    main()
