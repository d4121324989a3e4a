"""Run one benchmark script and write what it printed into RESULTS.md, with when, where and how.

    python benchmarks/record.py bench_kernels.py --no-storm --repeats 3

runs ``python benchmarks/bench_kernels.py --no-storm --repeats 3`` in a fresh process, shows its
output as it comes, and on success replaces (or appends) the section of ``benchmarks/RESULTS.md``
headed ``## Recorded: bench_kernels.py --no-storm --repeats 3`` with:

* the date (UTC), the CPU model, the core count, the load average before the run, Python, numpy
  and numba versions, and the ``SURVIVAL_EM_*`` / ``NUMBA_*`` settings of the environment;
* the exact command;
* the script's output, verbatim.

So every figure in RESULTS.md under such a heading can be regenerated with the command it
names, rather than trusted. ``--results PATH`` (before the script's name) writes another
file (the tests use one). A run that fails records nothing and exits with the script's status.
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import platform
import re
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
HEADING = "## Recorded: "


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _versions() -> str:
    parts = [f"Python {platform.python_version()}"]
    for name in ("numpy", "scipy", "numba"):
        try:
            module = __import__(name)
        except ImportError:
            continue
        parts.append(f"{name} {module.__version__}")
    return ", ".join(parts)


def _affinity() -> str:
    """", run on CPUs [..]" when this process may use fewer than all cores (taskset), else ""."""
    try:
        cpus = sorted(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return ""
    return "" if len(cpus) == os.cpu_count() else f", run on CPUs {cpus}"


def machine_lines() -> list[str]:
    """The lines that say when, where and under which settings a run was made."""
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg()) if hasattr(os, "getloadavg") else "n/a"
    settings = {k: v for k, v in sorted(os.environ.items())
                if k.startswith(("SURVIVAL_EM_", "NUMBA_", "OMP_", "OPENBLAS_"))}
    return [
        f"- date: {dt.datetime.now(dt.UTC):%Y-%m-%d %H:%M} UTC",
        f"- machine: {_cpu()}, {os.cpu_count()} logical cores{_affinity()}, load average {load} "
        "before the run",
        f"- software: {_versions()}",
        f"- settings: {', '.join(f'{k}={v}' for k, v in settings.items()) or 'the defaults'}",
    ]


def section(title: str, command: str, output: str) -> str:
    body = "\n".join([f"{HEADING}{title}", "", *machine_lines(), f"- command: `{command}`", "",
                      "```text", output.rstrip("\n"), "```", ""])
    return body + "\n"


def replace_section(text: str, title: str, new: str) -> str:
    """``text`` with the section headed ``## Recorded: title`` replaced by ``new`` (appended
    when there is none); a section ends at the next ``## `` heading."""
    pattern = re.compile(rf"^{re.escape(HEADING + title)}\n.*?(?=^## |\Z)", re.M | re.S)
    if pattern.search(text):
        return pattern.sub(lambda _: new, text, count=1)
    return text.rstrip("\n") + "\n\n" + new


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("script", help="a benchmark script of this folder, e.g. bench_kernels.py")
    parser.add_argument("args", nargs=argparse.REMAINDER, help="its arguments")
    parser.add_argument("--results", type=Path, default=HERE / "RESULTS.md", help="the file to write")
    ns = parser.parse_args(argv)
    script = (HERE / ns.script) if not Path(ns.script).is_absolute() else Path(ns.script)
    if not script.is_file():
        parser.error(f"`script` {ns.script!r}: no such file in {HERE}")
    cmd = [sys.executable, str(script), *ns.args]
    shown = " ".join(["python", f"benchmarks/{script.name}", *ns.args])
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    lines = []
    for line in proc.stdout:
        sys.stdout.write(line)
        lines.append(line)
    if proc.wait() != 0:
        print(f"record: {shown} exited with {proc.returncode}; nothing recorded", file=sys.stderr)
        return proc.returncode
    title = " ".join([script.name, *ns.args])
    old = ns.results.read_text(encoding="utf-8") if ns.results.exists() else "# Benchmark results\n"
    ns.results.write_text(replace_section(old, title, section(title, shown, "".join(lines))),
                          encoding="utf-8")
    print(f"record: wrote the section '{HEADING}{title}' of {ns.results}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
