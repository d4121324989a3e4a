"""Where a ``python -m survival_em.verify`` run spends its time (``--timings``).

Each stage of a run is one call: a shared computation that several rows read (planning on
the model, EM on the model, the tiny models) or the producer of a few rows. :class:`Timings`
records each stage's wall and CPU seconds (``time.process_time``: every thread of the
process, so the kernels' worker threads count) and the ids of the rows it produced.
"""

from __future__ import annotations

import time
from typing import NamedTuple

__all__ = ["StageTime", "Timings", "format_timings"]


class StageTime(NamedTuple):
    """One stage: its name, the rows it produced, its seconds, and whether it is a shared
    computation (read by several rows, producing none itself)."""

    stage: str
    rows: tuple[str, ...]
    wall_s: float
    cpu_s: float
    shared: bool = False


def _row_ids(out) -> tuple[str, ...]:
    from survival_em.verify.checks import CheckResult

    if isinstance(out, CheckResult):
        return (out.id,)
    if isinstance(out, list) and all(isinstance(r, CheckResult) for r in out):
        return tuple(r.id for r in out)
    return ()


class Timings:
    """A list of :class:`StageTime`, filled by :meth:`run`."""

    def __init__(self) -> None:
        self.stages: list[StageTime] = []

    def run(self, stage: str, fn, *args, **kwargs):
        """``fn(*args, **kwargs)``, timed as ``stage``; the rows it returns are recorded."""
        return self._time(False, stage, fn, args, kwargs)

    def shared(self, stage: str, fn, *args, **kwargs):
        """``fn(*args, **kwargs)``, timed as the shared computation ``stage``."""
        return self._time(True, stage, fn, args, kwargs)

    def _time(self, shared, stage, fn, args, kwargs):
        wall, cpu = time.perf_counter(), time.process_time()
        out = fn(*args, **kwargs)
        self.stages.append(StageTime(stage, () if shared else _row_ids(out),
                                     time.perf_counter() - wall, time.process_time() - cpu, shared))
        return out

    def as_json(self) -> list[dict]:
        return [s._asdict() | {"rows": list(s.rows)} for s in self.stages]


def format_timings(timings: Timings, total_wall: float | None = None) -> str:
    """The stages as a table (wall and CPU seconds), slowest first, with the total."""
    stages = sorted(timings.stages, key=lambda s: -s.wall_s)
    whole = "whole run (imports, printing too; CPU since start)"
    width = max([len(whole)] + [len(s.stage) for s in stages])
    def rows(s):
        return "(shared)" if s.shared else " ".join(s.rows) or "-"

    rows_w = max([len("rows")] + [len(rows(s)) for s in stages])
    lines = [f"{'stage':<{width}}  {'rows':<{rows_w}} {'wall s':>8} {'CPU s':>8}",
             "-" * (width + rows_w + 20)]
    for s in stages:
        lines.append(f"{s.stage:<{width}}  {rows(s):<{rows_w}} "
                     f"{s.wall_s:>8.2f} {s.cpu_s:>8.2f}")
    wall = sum(s.wall_s for s in stages)
    cpu = sum(s.cpu_s for s in stages)
    lines.append(f"{'stages in all':<{width}}  {'':<{rows_w}} {wall:>8.2f} {cpu:>8.2f}")
    if total_wall is not None:
        lines.append(f"{whole:<{width}}  "
                     f"{'':<{rows_w}} {total_wall:>8.2f} {time.process_time():>8.2f}")
    return "\n".join(lines)
