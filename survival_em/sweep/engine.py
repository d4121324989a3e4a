"""Run a :class:`~survival_em.sweep.tasks.SweepSpec` on dask.distributed, keeping every result.

The engine is Dask's: :func:`connect` gives a ``distributed.Client`` on a running cluster
(``scheduler`` or ``DASK_SCHEDULER_ADDRESS``) or on a ``LocalCluster`` of worker processes
sized to the machine; :func:`run_sweep` submits the tasks in batches and collects them with
``distributed.as_completed``. Dask reschedules the batches of a worker that dies, so a killed
worker loses no result; a batch Dask gives up on (``KilledWorker`` after its retries) becomes
error rows.

The output directory
--------------------
* ``sweep.json``: the kind and config; ``--resume`` refuses a directory of another sweep.
* ``journal.jsonl``: one line ``{"key", "rows"}`` per finished task, appended and flushed as it
  arrives (a line cut short by a kill is dropped on resume): what ``--resume`` skips.
* ``results.csv``: rows appended as they arrive, then rewritten in the tasks' order when the
  sweep ends or is interrupted, so the same sweep gives the same file byte for byte.
* ``summary.json`` and ``figure.png`` (:mod:`survival_em.sweep.summary`).
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import NamedTuple

from survival_em.sweep.tasks import SweepError, SweepSpec, error_rows, run_batch

__all__ = ["SweepResult", "connect", "run_sweep", "read_journal", "format_csv"]

#: The environment variable naming a running scheduler (Dask's own convention).
SCHEDULER_ENV = "DASK_SCHEDULER_ADDRESS"


class SweepResult(NamedTuple):
    """rows in the tasks' order; tasks computed now and found done (``--resume``); seconds
    of this run; the number of workers; the summary (:func:`~survival_em.sweep.summary.summarize`)."""

    out_dir: Path
    rows: list
    computed: int
    skipped: int
    total: int
    seconds: float
    workers: int
    summary: dict


@contextlib.contextmanager
def connect(scheduler: str | None = None, workers: int | None = None):
    """A ``distributed.Client``: on ``scheduler`` (or ``$DASK_SCHEDULER_ADDRESS``) if given, else
    on a ``LocalCluster`` of ``workers`` single-threaded processes (default: one per core),
    listening on 127.0.0.1 with random ports (its HTTP server too). Both close on exit."""
    from distributed import Client, LocalCluster

    address = scheduler or os.environ.get(SCHEDULER_ENV) or None
    if address:
        if workers is not None:
            raise SweepError(f"`--workers` is {workers!r}: a running cluster ({address}) has its own")
        try:
            client = Client(address, timeout="30s")
        except OSError as exc:
            raise SweepError(f"`--scheduler` is {address!r}: cannot connect ({exc})") from None
        with client:
            yield client
        return
    n = workers if workers is not None else (os.cpu_count() or 1)
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise SweepError(f"`--workers` is {workers!r}: expected an integer >= 1")
    with LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address="127.0.0.1:0", silence_logs=40) as cluster, Client(cluster) as client:
        yield client


def _cell(value) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value)  # round-trips exactly
    return str(value)


def format_csv(columns, rows) -> str:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    for row in rows:
        writer.writerow([_cell(row.get(c)) for c in columns])
    return buf.getvalue()


def read_journal(path: Path) -> dict[str, list[dict]]:
    """``{key: rows}`` of a journal. Every line ending in a newline must parse; a last line
    without one (a kill mid-write) is cut off the file, so appending goes on cleanly."""
    done: dict[str, list[dict]] = {}
    if not path.exists():
        return done
    data = path.read_bytes()
    *lines, tail = data.split(b"\n")
    for i, line in enumerate(lines):
        try:
            entry = json.loads(line)
            key, rows = entry["key"], entry["rows"]
        except (ValueError, KeyError, TypeError):
            raise SweepError(f"`{path}` line {i + 1} is not a journal entry: {line[:80]!r}") from None
        done.setdefault(key, rows)
    if tail:
        with open(path, "r+b") as f:
            f.truncate(len(data) - len(tail))
    return done


def _prepare(spec: SweepSpec, out: Path, resume: bool) -> dict[str, list[dict]]:
    out.mkdir(parents=True, exist_ok=True)
    meta_path, journal = out / "sweep.json", out / "journal.jsonl"
    meta = {"kind": spec.kind, "config": json.loads(json.dumps(spec.config))}
    if meta_path.exists() or journal.exists():
        if not resume:
            raise SweepError(f"`--out` {str(out)!r} holds a sweep already: pass --resume to finish it, "
                             "or another directory")
        old = json.loads(meta_path.read_text()) if meta_path.exists() else None
        if old != meta:
            raise SweepError(f"`--out` {str(out)!r} holds another sweep ({old}), not {meta}")
    else:
        meta_path.write_text(json.dumps(meta, indent=2) + "\n")
    done = read_journal(journal)
    keys = {t.key for t in spec.tasks}
    stray = [k for k in done if k not in keys]
    if stray:
        raise SweepError(f"`--out` {str(out)!r}: journal key {stray[0]!r} is not a task of this sweep")
    _write_csv(spec, out, done)  # after a kill the live CSV may end mid-row: start from the journal
    return done


def _check_memory(spec: SweepSpec, client) -> None:
    if not spec.task_memory:
        return
    for address, info in client.scheduler_info()["workers"].items():
        limit, threads = info.get("memory_limit") or 0, info.get("nthreads", 1)
        if limit and limit < spec.task_memory * threads:
            raise SweepError(
                f"worker {address} has memory_limit {limit / 2**30:.2f} GiB for {threads} thread(s); "
                f"a {spec.kind} task needs {spec.task_memory / 2**30:.2f} GiB (grid_task_memory): "
                "start workers with --memory-limit, or fewer threads / workers")


def _batches(tasks, size: int):
    return [tasks[i:i + size] for i in range(0, len(tasks), size)]


def _write_csv(spec: SweepSpec, out: Path, done: dict) -> list:
    """``results.csv`` of the tasks in ``done``, in the tasks' order (written whole, then renamed)."""
    rows = [r for t in spec.tasks if t.key in done for r in done[t.key]]
    tmp = out / "results.csv.tmp"
    tmp.write_text(",".join(spec.columns) + "\n" + format_csv(spec.columns, rows))
    os.replace(tmp, out / "results.csv")
    return rows


def _write_outputs(spec: SweepSpec, out: Path, done: dict, plot: bool) -> tuple[list, dict]:
    from survival_em.sweep.summary import summarize, write_figure

    rows = _write_csv(spec, out, done)
    summary = summarize(spec, rows)
    summary["tasks_done"], summary["tasks_total"] = len(done), len(spec.tasks)
    if spec.task_memory:  # the stated need, checked against the workers' memory_limit
        summary["task_memory_bytes"] = spec.task_memory
    (out / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=True) + "\n")
    if plot and rows:
        write_figure(spec, rows, out / "figure.png")
    return rows, summary


def run_sweep(spec: SweepSpec, out_dir, *, client=None, scheduler: str | None = None,
              workers: int | None = None, resume: bool = False, batch: int | None = None,
              progress: bool | None = None, plot: bool = True, on_result=None) -> SweepResult:
    """Run ``spec`` into ``out_dir`` (module docstring) on ``client``, or on :func:`connect`'s.

    batch: tasks per Dask task (default: 1 for grid and sarsa; for claims about 8 batches per
    worker, at most 50 models). progress: a tqdm bar of tasks done / total with rate and ETA
    (default: when stderr is a terminal). on_result(key, rows): called as each task's rows are
    kept (tests interrupt or kill workers from it). An interrupt (KeyboardInterrupt) keeps what
    finished, writes the outputs and propagates."""
    out = Path(out_dir)
    done = _prepare(spec, out, resume)
    skipped = len(done)
    if client is None:
        with connect(scheduler, workers) as c:
            return run_sweep(spec, out, client=c, resume=True, batch=batch, progress=progress,
                             plot=plot, on_result=on_result)._replace(skipped=skipped)
    from distributed import as_completed
    from tqdm.auto import tqdm

    _check_memory(spec, client)
    n_workers = len(client.scheduler_info()["workers"])
    todo = [t for t in spec.tasks if t.key not in done]
    if batch is None:
        batch = (1 if spec.kind != "claims"
                 else max(1, min(50, math.ceil(len(todo) / (8 * max(1, n_workers))))))
    if isinstance(batch, bool) or not isinstance(batch, int) or batch < 1:
        raise SweepError(f"`--batch` is {batch!r}: expected an integer >= 1")
    groups = _batches(todo, batch)
    from dask.base import tokenize

    t0 = time.perf_counter()
    futures = {client.submit(run_batch, spec.kind, spec.config, [tuple(t) for t in g],
                             key=f"sweep-{spec.kind}-{i}-{tokenize(spec.kind, spec.config, g)}"): g
               for i, g in enumerate(groups)}
    computed = 0
    show = sys.stderr.isatty() if progress is None else progress
    bar = tqdm(total=len(spec.tasks), initial=skipped, unit="task", disable=not show,
               file=sys.stderr, dynamic_ncols=True, smoothing=0.1)
    journal = open(out / "journal.jsonl", "a", encoding="utf-8")  # noqa: SIM115 (closed below)
    csv_live = open(out / "results.csv", "a", encoding="utf-8")  # noqa: SIM115 (header: _prepare)
    try:
        for fut in as_completed(list(futures)):
            group = futures.pop(fut)
            try:
                results = fut.result()
            except Exception as exc:  # the batch itself failed (e.g. KilledWorker): error rows
                msg = f"{type(exc).__name__}: {exc}"
                results = [(t.key, error_rows(spec.kind, spec.config, t.params, msg)) for t in group]
            for key, rows in results:
                journal.write(json.dumps({"key": key, "rows": rows}) + "\n")
                csv_live.write(format_csv(spec.columns, rows))
                done[key] = rows
                computed += 1
            journal.flush()
            os.fsync(journal.fileno())
            csv_live.flush()
            bar.update(len(results))
            if on_result is not None:
                for key, rows in results:
                    on_result(key, rows)
    finally:
        bar.close()
        for fut in futures:
            fut.cancel()
        journal.close()
        csv_live.close()
        interrupted = len(done) < len(spec.tasks)
        rows, summary = _write_outputs(spec, out, done, plot and not interrupted)
    seconds = time.perf_counter() - t0
    return SweepResult(out, rows, computed, skipped, len(spec.tasks), seconds, n_workers, summary)
