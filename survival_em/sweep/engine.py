"""Run a :class:`~survival_em.sweep.tasks.SweepSpec` on dask.distributed, keeping every result.

The engine is Dask's: :func:`connect` gives a ``distributed.Client`` on a running cluster
(``scheduler`` or ``DASK_SCHEDULER_ADDRESS``) or on a ``LocalCluster`` of worker processes
sized to the machine; :func:`run_sweep` submits the tasks in batches and collects them with
``distributed.as_completed``. Dask reschedules the batches of a worker that dies, so a killed
worker loses no result; a batch Dask gives up on (``KilledWorker`` after its retries) becomes
error rows.

Before anything is created
--------------------------
:func:`plan_sweep` checks every argument, the output folder (a folder or creatable; a sweep's
folder only with ``--resume``, of the same sweep, its journal readable) and the memory the
results will take, without creating, writing or connecting; :func:`run_sweep` then connects
(a ``tcp://`` scheduler is probed first, so an unreachable one fails at once) and checks the
workers' memory, and only then creates the folder. A write that fails while it is being set up
removes what this run created, never what was there before.

The output directory
--------------------
* ``sweep.json``: the kind and config; ``--resume`` refuses a directory of another sweep.
* ``journal.jsonl``: one line ``{"key", "rows"}`` per finished task, appended and flushed as it
  arrives: what ``--resume`` skips (:func:`read_journal`: a last line cut short by a kill is
  dropped with a :class:`SweepWarning` and its task runs again; a line repeated whole counts
  once; any other bad line is an error naming the file and the line).
* ``results.csv``: rows appended as they arrive, then rewritten in the tasks' order when the
  sweep ends or is interrupted, so the same sweep gives the same file byte for byte.
* ``summary.json`` and ``figure.png`` (:mod:`survival_em.sweep.summary`).

The tasks are never listed (:class:`~survival_em.sweep.tasks.SeedTasks`): they are made batch
by batch as the sweep runs, with a bounded number of batches in flight.
"""

from __future__ import annotations

import contextlib
import csv
import io
import itertools
import json
import math
import os
import socket
import sys
import time
import warnings
from pathlib import Path
from typing import NamedTuple

from survival_em.core.atomic import output_problem
from survival_em.core.resources import available_memory, format_bytes
from survival_em.sweep.tasks import SweepError, SweepSpec, as_tasks, error_rows, run_batch

__all__ = ["SweepResult", "SweepPlan", "SweepWarning", "connect", "plan_sweep", "run_sweep",
           "read_journal", "format_csv", "results_memory"]

#: The environment variable naming a running scheduler (Dask's own convention).
SCHEDULER_ENV = "DASK_SCHEDULER_ADDRESS"
#: Dask's address schemes; those over TCP are probed with a socket before Dask connects.
SCHEMES = ("tcp", "tls", "ws", "wss", "inproc", "ucx")
_TCP_SCHEMES = ("tcp", "tls", "ws", "wss")
#: Seconds to reach a scheduler, and to wait for its first worker.
CONNECT_TIMEOUT_S = 30
WORKER_WAIT_S = 60
#: Memory this process holds per task and per row until the sweep ends (the rows for
#: results.csv and summary.json): measured with tracemalloc on claims rows read back from a
#: journal, 760 bytes a row held and 830 more while summarize runs; 2 KiB a row bounds both.
TASK_BYTES = 256
ROW_BYTES = 2048
#: Batches in flight per worker thread (at least _MIN_IN_FLIGHT): the rest wait, unmade.
IN_FLIGHT_PER_THREAD = 4
_MIN_IN_FLIGHT = 8
#: Files a sweep writes in its folder; a folder holding one of them and no sweep.json is refused.
OUTPUT_FILES = ("sweep.json", "journal.jsonl", "results.csv", "summary.json", "figure.png")


class SweepWarning(UserWarning):
    """A journal line was dropped (cut short by a kill): its task runs again."""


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


def _scheduler_address(scheduler: str | None) -> tuple[str, str] | None:
    """(address, the flag it came from) of ``scheduler`` or ``$DASK_SCHEDULER_ADDRESS``, its
    form checked (a scheme of :data:`SCHEMES`; HOST:PORT over TCP), or None for a LocalCluster."""
    flag = "--scheduler"
    if scheduler is None or scheduler == "":
        scheduler, flag = os.environ.get(SCHEDULER_ENV) or None, f"${SCHEDULER_ENV}"
    if scheduler is None:
        return None
    address = str(scheduler).strip()
    scheme, sep, rest = address.partition("://")
    if not sep:
        scheme, rest = "tcp", address
    if scheme not in SCHEMES:
        raise SweepError(f"`{flag}` is {scheduler!r}: the scheme {scheme!r} is not one of Dask's "
                         f"({', '.join(SCHEMES)})")
    if scheme in _TCP_SCHEMES:
        host, colon, port = rest.rpartition(":")
        if (not colon or not host.strip("[]") or "/" in host or not port.isdigit()
                or not 0 < int(port) < 65536):
            raise SweepError(f"`{flag}` is {scheduler!r}: expected {scheme}://HOST:PORT (PORT 1..65535)")
    return address, flag


def _probe(address: str, flag: str) -> None:
    """A TCP connection to ``address`` (a scheme over TCP), closed at once: a refused or
    unresolvable address fails now, not after Dask's retries until its timeout."""
    scheme, sep, rest = address.partition("://")
    if sep and scheme not in _TCP_SCHEMES:
        return
    host, _, port = rest.rpartition(":") if sep else address.rpartition(":")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=CONNECT_TIMEOUT_S):
            pass
    except OSError as exc:
        raise SweepError(f"`{flag}` is {address!r}: cannot connect ({exc.strerror or exc})") from None


@contextlib.contextmanager
def connect(scheduler: str | None = None, workers: int | None = None):
    """A ``distributed.Client``: on ``scheduler`` (or ``$DASK_SCHEDULER_ADDRESS``) if given, else
    on a ``LocalCluster`` of ``workers`` single-threaded processes (default: one per core),
    listening on 127.0.0.1 with random ports (its HTTP server too). Both close on exit.

    A scheduler reached over TCP is probed with a socket first (a refused port fails at once);
    :class:`SweepError` names the flag for a bad or unreachable address and a bad ``workers``."""
    _check_count_arg("--workers", workers)
    found = _scheduler_address(scheduler)
    if found is not None:
        address, flag = found
        if workers is not None:
            raise SweepError(f"`--workers` is {workers!r}: a running cluster ({address}) has its own")
        _probe(address, flag)
        from distributed import Client

        try:
            client = Client(address, timeout=f"{CONNECT_TIMEOUT_S}s")
        except (OSError, ValueError) as exc:
            raise SweepError(f"`{flag}` is {address!r}: cannot connect ({_one_line(exc)})") from None
        with client:
            yield client
        return
    from distributed import Client, LocalCluster

    n = workers if workers is not None else (os.cpu_count() or 1)
    with LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address="127.0.0.1:0", silence_logs=40) as cluster, Client(cluster) as client:
        yield client


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def _check_count_arg(name: str, value) -> None:
    """``value`` is None or an integer >= 1 (``--workers``, ``--batch``)."""
    if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
        raise SweepError(f"`{name}` is {value!r}: expected an integer >= 1")


def _cell(value) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value)  # round-trips exactly
    return str(value)


def format_csv(columns, rows) -> str:
    """``rows`` (dicts) as CSV lines of ``columns``, floats by ``repr`` (exact), None empty."""
    buf = io.StringIO()
    _write_rows(buf, columns, rows)
    return buf.getvalue()


def _write_rows(fh, columns, rows) -> None:
    writer = csv.writer(fh, lineterminator="\n")
    for row in rows:
        writer.writerow([_cell(row.get(c)) for c in columns])


class _Journal(NamedTuple):
    done: dict  # key -> rows, each key once
    valid_bytes: int  # the length of the journal's whole lines; a torn last line lies beyond


def _entry(path: Path, number: int, line: bytes) -> tuple[str, list]:
    try:
        entry = json.loads(line)
        key, rows = entry["key"], entry["rows"]
    except (ValueError, KeyError, TypeError):
        key = rows = None
    if not isinstance(key, str) or not isinstance(rows, list) or not all(isinstance(r, dict) for r in rows):
        raise SweepError(f"`{path}` line {number} is not a journal entry: {line[:80]!r}")
    return key, rows


def _scan_journal(path: Path) -> _Journal:
    """Read ``path`` line by line (a missing file is an empty journal); nothing is changed."""
    done: dict[str, list] = {}
    first: dict[str, int] = {}
    valid = 0
    try:
        fh = open(path, "rb")  # noqa: SIM115 (closed below)
    except FileNotFoundError:
        return _Journal(done, 0)
    except OSError as exc:
        raise SweepError(f"`{path}` cannot be read ({exc.strerror or exc})") from None
    with fh:
        for number, line in enumerate(fh, start=1):
            if not line.endswith(b"\n"):  # the last line, cut short by a kill mid-write
                warnings.warn(f"`{path}` line {number} is cut short (a write was interrupted): "
                              "dropped, its task runs again", SweepWarning, stacklevel=3)
                break
            key, rows = _entry(path, number, line)
            if key in done and done[key] != rows:
                raise SweepError(f"`{path}` line {number} gives other rows for the task {key!r} "
                                 f"of line {first[key]}")
            if key not in done:
                done[key], first[key] = rows, number
            valid += len(line)
    return _Journal(done, valid)


def read_journal(path) -> dict[str, list[dict]]:
    """``{key: rows}`` of a journal, without changing it. Every line ending in a newline must be
    an entry (:class:`SweepError` names the file and line); a line repeated with the same rows
    counts once; a last line without a newline (a kill mid-write) is dropped with a
    :class:`SweepWarning` (the sweep cuts it off the file when it resumes)."""
    return _scan_journal(Path(path)).done


class SweepPlan(NamedTuple):
    """What :func:`run_sweep` will do, found by :func:`plan_sweep` without creating anything:
    the folder; the tasks (with ``position``); ``done``: position → rows of the tasks its journal
    holds; ``resume``: the folder holds this sweep; ``journal_bytes``: the journal's whole lines
    (a torn last line beyond them is cut off); ``memory``: bytes of results this process will
    hold (:func:`results_memory`); the scheduler (address, flag) or None; ``workers``."""

    out_dir: Path
    tasks: object
    done: dict
    resume: bool
    journal_bytes: int
    memory: int
    scheduler: tuple | None
    workers: int | None

    @property
    def total(self) -> int:
        return len(self.tasks)


def results_memory(n_tasks: int, rows_per_task: int) -> int:
    """Bytes this process holds for the results of ``n_tasks`` tasks by the sweep's end:
    ``TASK_BYTES`` per task and ``ROW_BYTES`` per row, ``rows_per_task`` rows a task (at least 1)."""
    return n_tasks * (TASK_BYTES + ROW_BYTES * max(1, rows_per_task))


def _check_results_memory(spec: SweepSpec, n_tasks: int, need: int, max_memory) -> None:
    if max_memory is None:
        limit, source = available_memory(), "available on this machine"
    else:
        limit, source = max_memory, "allowed by `--max-memory`"
    if limit is None or math.isinf(limit) or need <= limit:
        return
    raise SweepError(
        f"the sweep has {n_tasks:,} tasks (up to {n_tasks * max(1, spec.rows_per_task):,} rows), "
        f"whose results this process holds until it ends: about {format_bytes(need)}, more than the "
        f"{format_bytes(limit)} {source}; split it into smaller sweeps, or pass `--max-memory SIZE` "
        "(or `--max-memory unlimited`) to insist")


def _check_out(spec: SweepSpec, out_dir, resume: bool, tasks) -> tuple[Path, bool, dict, int]:
    """(folder, holds this sweep, done by position, journal bytes) of ``out_dir``, or SweepError."""
    if out_dir is None or str(out_dir) == "":
        raise SweepError("`--out` is empty: expected a folder")
    out = Path(out_dir)
    problem = output_problem(out, folder=True)
    if problem:
        raise SweepError(f"`--out` {problem}")
    meta_path, journal = out / "sweep.json", out / "journal.jsonl"
    meta = {"kind": spec.kind, "config": json.loads(json.dumps(spec.config))}
    if not out.exists():
        return out, False, {}, 0
    if not (meta_path.exists() or journal.exists()):
        found = [name for name in OUTPUT_FILES if (out / name).exists()]
        if found:
            raise SweepError(f"`--out` {str(out)!r} holds {found[0]} but no sweep.json: not a sweep's "
                             "folder; choose another")
        return out, False, {}, 0
    if not resume:
        raise SweepError(f"`--out` {str(out)!r} holds a sweep already: pass --resume to finish it, "
                         "or another directory")
    if not meta_path.exists():
        raise SweepError(f"`--out` {str(out)!r} holds journal.jsonl but no sweep.json: not this sweep")
    try:
        old = json.loads(meta_path.read_bytes())
    except (OSError, ValueError) as exc:
        raise SweepError(f"`{meta_path}` cannot be read as JSON ({_one_line(exc)})") from None
    if old != meta:
        raise SweepError(f"`--out` {str(out)!r} holds another sweep ({old}), not {meta}")
    found = _scan_journal(journal)
    done = {}
    for key, rows in found.done.items():
        i = tasks.position(key)
        if i is None:
            raise SweepError(f"`--out` {str(out)!r}: journal key {key!r} is not a task of this sweep")
        done[i] = rows
    return out, True, done, found.valid_bytes


def plan_sweep(spec: SweepSpec, out_dir, *, scheduler: str | None = None, workers: int | None = None,
               resume: bool = False, batch: int | None = None, max_memory: float | None = None,
               client=None) -> SweepPlan:
    """Check everything :func:`run_sweep` can check before it connects or creates anything.

    ``workers`` and ``batch``: None or integers >= 1; ``scheduler`` (or
    ``$DASK_SCHEDULER_ADDRESS``, unless a ``client`` is given): a Dask address, and then no
    ``workers``; ``out_dir``: a folder, or one that can be made, holding this sweep only with
    ``resume`` (its journal read, keys checked); the results' memory (:func:`results_memory`)
    within ``max_memory`` (bytes; None: what the machine has available; inf: no check).
    Raises :class:`SweepError` naming the argument; reads, never writes."""
    _check_count_arg("--workers", workers)
    _check_count_arg("--batch", batch)
    found = None if client is not None else _scheduler_address(scheduler)
    if found is not None and workers is not None:
        raise SweepError(f"`--workers` is {workers!r}: a running cluster ({found[0]}) has its own")
    tasks = as_tasks(spec.tasks)
    need = results_memory(len(tasks), spec.rows_per_task)
    _check_results_memory(spec, len(tasks), need, max_memory)
    out, resumed, done, valid = _check_out(spec, out_dir, resume, tasks)
    return SweepPlan(out, tasks, done, resumed, valid, need, found, workers)


def _prepare(spec: SweepSpec, plan: SweepPlan) -> None:
    """Create the folder and its files as :func:`plan_sweep` found them; on any failure remove
    exactly what this call created, and an OSError becomes a :class:`SweepError`."""
    out = plan.out_dir
    missing = []
    p = out
    while not p.exists() and p != p.parent:
        missing.append(p)
        p = p.parent
    created: list[Path] = []
    try:
        for d in reversed(missing):
            d.mkdir()
            created.append(d)
        meta_path, journal = out / "sweep.json", out / "journal.jsonl"
        for path in (meta_path, journal, out / "results.csv", out / "results.csv.tmp"):
            if not path.exists():
                created.append(path)
        if not plan.resume:
            meta = {"kind": spec.kind, "config": json.loads(json.dumps(spec.config))}
            meta_path.write_text(json.dumps(meta, indent=2) + "\n")
        with open(journal, "ab") as fh:  # cut off a torn last line, so appending goes on cleanly
            fh.truncate(plan.journal_bytes)
        _write_csv(spec, out, plan.done)  # the live CSV may end mid-row: from the journal
    except BaseException as exc:
        for path in reversed(created):  # the files, then the folders, innermost first
            with contextlib.suppress(OSError):
                path.rmdir() if path.is_dir() else path.unlink()
        if isinstance(exc, OSError):
            raise SweepError(f"`--out` {str(out)!r} cannot be written ({exc.strerror or _one_line(exc)})"
                             ) from None
        raise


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


def _wait_for_workers(client) -> int:
    """The number of workers, once there is one (:class:`SweepError` after ``WORKER_WAIT_S``)."""
    if not client.scheduler_info()["workers"]:
        try:
            client.wait_for_workers(1, timeout=WORKER_WAIT_S)
        except TimeoutError:
            raise SweepError(f"the cluster at {client.scheduler_info()['address']} has no worker "
                             f"({WORKER_WAIT_S} s waited): start workers, or leave --scheduler out") from None
    return len(client.scheduler_info()["workers"])


def _batches(tasks, done: dict, size: int):
    """Lists of ``size`` ``(position, task)`` of the tasks not in ``done``, made as they are taken."""
    todo = ((i, tasks[i]) for i in range(len(tasks)) if i not in done)
    while group := list(itertools.islice(todo, size)):
        yield group


def _write_csv(spec: SweepSpec, out: Path, done: dict) -> list:
    """``results.csv`` of the tasks in ``done`` (position → rows), in the tasks' order (written
    whole, then renamed); the rows in that order."""
    rows = [r for i in sorted(done) for r in done[i]]
    tmp = out / "results.csv.tmp"
    with open(tmp, "w", encoding="utf-8", newline="") as fh:
        fh.write(",".join(spec.columns) + "\n")
        _write_rows(fh, spec.columns, rows)
    os.replace(tmp, out / "results.csv")
    return rows


def _write_outputs(spec: SweepSpec, out: Path, tasks, done: dict, plot: bool) -> tuple[list, dict]:
    from survival_em.sweep.summary import summarize, write_figure

    rows = _write_csv(spec, out, done)
    summary = summarize(spec, rows)
    summary["tasks_done"], summary["tasks_total"] = len(done), len(tasks)
    if spec.task_memory:  # the stated need, checked against the workers' memory_limit
        summary["task_memory_bytes"] = spec.task_memory
    (out / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=True) + "\n")
    if plot and rows:
        write_figure(spec, rows, out / "figure.png")
    return rows, summary


def run_sweep(spec: SweepSpec, out_dir, *, client=None, scheduler: str | None = None,
              workers: int | None = None, resume: bool = False, batch: int | None = None,
              progress: bool | None = None, plot: bool = True, on_result=None,
              max_memory: float | None = None) -> SweepResult:
    """Run ``spec`` into ``out_dir`` (module docstring) on ``client``, or on :func:`connect`'s.

    Everything :func:`plan_sweep` checks is checked first, then the cluster is reached and the
    workers' memory checked; the folder is created only then. batch: tasks per Dask task
    (default: 1 for grid and sarsa; for claims about 8 batches per worker, at most 50 models).
    progress: a tqdm bar of tasks done / total with rate and ETA (default: when stderr is a
    terminal). on_result(key, rows): called as each task's rows are kept (tests interrupt or
    kill workers from it). max_memory: bytes the results may take in this process (None: what
    is available). An interrupt (KeyboardInterrupt) keeps what finished, writes the outputs and
    propagates."""
    plan = plan_sweep(spec, out_dir, scheduler=scheduler, workers=workers, resume=resume, batch=batch,
                      max_memory=max_memory, client=client)
    if client is None:
        with connect(scheduler, workers) as c:
            return _run(spec, plan, c, batch, progress, plot, on_result)
    return _run(spec, plan, client, batch, progress, plot, on_result)


def _run(spec: SweepSpec, plan: SweepPlan, client, batch, progress, plot, on_result) -> SweepResult:
    from distributed import as_completed
    from tqdm.auto import tqdm

    n_workers = _wait_for_workers(client)
    _check_memory(spec, client)
    tasks, done = plan.tasks, dict(plan.done)
    skipped, total = len(done), len(tasks)
    if batch is None:
        batch = (1 if spec.kind != "claims"
                 else max(1, min(50, math.ceil((total - skipped) / (8 * n_workers)))))
    _prepare(spec, plan)
    from dask.base import tokenize

    threads = sum(w.get("nthreads", 1) for w in client.scheduler_info()["workers"].values())
    in_flight = max(_MIN_IN_FLIGHT, IN_FLIGHT_PER_THREAD * threads)
    groups = _batches(tasks, done, batch)
    futures: dict = {}
    pending = as_completed()
    numbered = itertools.count()

    def submit_next() -> None:
        group = next(groups, None)
        if group is not None:
            ts = [tuple(t) for _, t in group]
            key = f"sweep-{spec.kind}-{next(numbered)}-{tokenize(spec.kind, spec.config, ts)}"
            fut = client.submit(run_batch, spec.kind, spec.config, ts, key=key)
            futures[fut] = group
            pending.add(fut)

    t0 = time.perf_counter()
    computed = 0
    show = sys.stderr.isatty() if progress is None else progress
    bar = tqdm(total=total, initial=skipped, unit="task", disable=not show,
               file=sys.stderr, dynamic_ncols=True, smoothing=0.1)
    journal = open(plan.out_dir / "journal.jsonl", "a", encoding="utf-8")  # noqa: SIM115 (closed below)
    csv_live = open(plan.out_dir / "results.csv", "a", encoding="utf-8")  # noqa: SIM115 (header: _prepare)
    try:
        for _ in range(in_flight):
            submit_next()
        for fut in pending:
            group = futures.pop(fut)
            try:
                results = fut.result()
            except Exception as exc:  # the batch itself failed (e.g. KilledWorker): error rows
                msg = f"{type(exc).__name__}: {exc}"
                results = [(t.key, error_rows(spec.kind, spec.config, t.params, msg)) for _, t in group]
            for (i, _), (key, rows) in zip(group, results, strict=True):
                journal.write(json.dumps({"key": key, "rows": rows}) + "\n")
                csv_live.write(format_csv(spec.columns, rows))
                done[i] = rows
                computed += 1
            journal.flush()
            os.fsync(journal.fileno())
            csv_live.flush()
            bar.update(len(results))
            submit_next()
            if on_result is not None:
                for key, rows in results:
                    on_result(key, rows)
    finally:
        bar.close()
        for fut in futures:
            fut.cancel()
        journal.close()
        csv_live.close()
        interrupted = len(done) < total
        rows, summary = _write_outputs(spec, plan.out_dir, tasks, done, plot and not interrupted)
    seconds = time.perf_counter() - t0
    return SweepResult(plan.out_dir, rows, computed, skipped, total, seconds, n_workers, summary)
