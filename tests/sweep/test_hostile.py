"""Hostile input to the sweep: bad options, output folders and journals, 10⁸ tasks.

Every refusal is one line on stderr, exit 2, and leaves no folder behind; a sweep's tasks are
counted, never listed; a journal with a torn last line or a repeated line still resumes.
"""

from __future__ import annotations

import csv
import errno
import itertools
import json
import math
import os
import re
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from survival_em.sweep import engine
from survival_em.sweep.cli import main
from survival_em.sweep.engine import SweepWarning, plan_sweep, read_journal, results_memory, run_sweep
from survival_em.sweep.tasks import (
    MAX_TASKS,
    GridTasks,
    SeedTasks,
    SweepError,
    Task,
    as_tasks,
    claims_sweep,
    grid_sweep,
    sarsa_sweep,
)

ROOT = Path(__file__).resolve().parents[2]
SMALL = ["claims", "--models", "random:0-3:3,2", "--horizon", "2", "--iterations", "2", "--no-plot"]
HUGE = "random:0-99999999:3,2"  # 10⁸ models


def _closed_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on (bound, then released)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err
    assert err.endswith("\n") and err.count("\n") == 1, err
    assert "Traceback" not in err and ": error: " in err, err
    return err


class _FakeClient:
    """The few calls run_sweep makes of a Client before it submits anything."""

    def __init__(self, workers: dict):
        self.workers = workers

    def scheduler_info(self):
        return {"address": "tcp://127.0.0.1:1", "workers": self.workers}

    def wait_for_workers(self, n, timeout=None):
        raise TimeoutError

    def submit(self, *args, **kwargs):  # pragma: no cover - the tests fail before
        raise AssertionError("nothing may be submitted")


ONE_WORKER = {"tcp://127.0.0.1:2": {"nthreads": 1, "memory_limit": 2**40}}


def _journal(path: Path, *lines: str | bytes) -> Path:
    path.write_bytes(b"".join(x if isinstance(x, bytes) else x.encode() for x in lines))
    return path


def _line(key: str, rows=()) -> str:
    return json.dumps({"key": key, "rows": list(rows)}) + "\n"


def _sweep_folder(path: Path, spec, *lines) -> Path:
    """A folder as a sweep of ``spec`` leaves it: sweep.json and a journal of ``lines``."""
    path.mkdir(parents=True, exist_ok=True)
    meta = {"kind": spec.kind, "config": spec.config}
    (path / "sweep.json").write_text(json.dumps(meta, indent=2) + "\n")
    _journal(path / "journal.jsonl", *lines)
    return path


# -- options: refused before anything is created ----------------------------------------------

@pytest.mark.parametrize("extra, message", [
    (["--workers", "0"], "`--workers` is 0: expected an integer >= 1"),
    (["--workers", "-3"], "`--workers` is -3"),
    (["--batch", "0"], "`--batch` is 0: expected an integer >= 1"),
    (["--batch", "-1"], "`--batch` is -1"),
    (["--scheduler", "nonsense"], "`--scheduler` is 'nonsense': expected tcp://HOST:PORT"),
    (["--scheduler", "tcp://127.0.0.1:0"], "expected tcp://HOST:PORT (PORT 1..65535)"),
    (["--scheduler", "tcp://127.0.0.1:65536"], "(PORT 1..65535)"),
    (["--scheduler", "tcp://:8786"], "`--scheduler` is 'tcp://:8786'"),
    (["--scheduler", "http://127.0.0.1:8786"], "the scheme 'http' is not one of Dask's"),
    (["--scheduler", "tcp://127.0.0.1:8786", "--workers", "2"], "`--workers` is 2: a running cluster"),
    (["--max-memory", "lots"], "`--max-memory` 'lots'"),
])
def test_bad_options_exit_2_in_one_line_and_create_nothing(extra, message, tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("DASK_SCHEDULER_ADDRESS", raising=False)
    out = tmp_path / "new" / "out"
    try:
        status = main([*SMALL, "--out", str(out), *extra])
    except SystemExit as exc:  # argparse's own errors (a bad --max-memory)
        status = exc.code
    assert status == 2
    assert message in _one_error_line(capsys)
    assert list(tmp_path.iterdir()) == []


def test_an_unreachable_scheduler_fails_at_once_and_creates_nothing(tmp_path, capsys, monkeypatch):
    """The port is probed before Dask connects (Dask retries a refused port until its 30 s
    timeout); nothing is created before the cluster answers."""
    port = _closed_port()
    monkeypatch.setattr(engine, "CONNECT_TIMEOUT_S", 5)
    assert main([*SMALL, "--out", str(tmp_path / "out"), "--scheduler", f"tcp://127.0.0.1:{port}"]) == 2
    assert f"`--scheduler` is 'tcp://127.0.0.1:{port}': cannot connect" in _one_error_line(capsys)
    assert list(tmp_path.iterdir()) == []
    monkeypatch.setenv("DASK_SCHEDULER_ADDRESS", f"tcp://127.0.0.1:{port}")
    assert main([*SMALL, "--out", str(tmp_path / "out")]) == 2
    assert "`$DASK_SCHEDULER_ADDRESS` is" in _one_error_line(capsys)
    assert list(tmp_path.iterdir()) == []


def test_argparse_errors_are_one_line(tmp_path, capsys):
    for args in ([*SMALL, "--out", str(tmp_path / "o"), "--horizon", "x"], ["claims", "--horizon", "2"],
                 ["nokind"]):
        with pytest.raises(SystemExit) as exc:
            main(args)
        assert exc.value.code == 2
        _one_error_line(capsys)
    assert list(tmp_path.iterdir()) == []


# -- the output folder ---------------------------------------------------------------------------

def test_an_out_that_is_a_file_or_under_one_exits_2(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("mine\n")
    cannot = "is a file, so the folder cannot be made"
    for out, message in [(f, "is a file, not a folder"), (f / "sub", cannot), (f / "a" / "b", cannot),
                         ("", "`--out` is empty")]:
        assert main([*SMALL, "--out", str(out)]) == 2
        assert message in _one_error_line(capsys)
    assert f.read_text() == "mine\n" and sorted(p.name for p in tmp_path.iterdir()) == ["file"]


def test_a_folder_of_other_files_or_of_a_sweep_is_refused_untouched(tmp_path, capsys):
    spec = claims_sweep("random:0-3:3,2", 2, 2)
    other = tmp_path / "other"
    other.mkdir()
    (other / "results.csv").write_text("someone's\n")
    assert main([*SMALL, "--out", str(other)]) == 2
    assert "holds results.csv but no sweep.json" in _one_error_line(capsys)
    assert [p.name for p in other.iterdir()] == ["results.csv"]
    done = _sweep_folder(tmp_path / "done", spec, _line("random:0:3,2"))
    before = {p.name: p.read_bytes() for p in done.iterdir()}
    assert main([*SMALL, "--out", str(done)]) == 2
    assert "holds a sweep already: pass --resume" in _one_error_line(capsys)
    (done / "sweep.json").write_text("{not json")
    assert main([*SMALL, "--out", str(done), "--resume"]) == 2
    assert f"`{done / 'sweep.json'}` cannot be read as JSON" in _one_error_line(capsys)
    (done / "sweep.json").unlink()
    assert main([*SMALL, "--out", str(done), "--resume"]) == 2
    assert "holds journal.jsonl but no sweep.json" in _one_error_line(capsys)
    assert {p.name: p.read_bytes() for p in done.iterdir()} == {"journal.jsonl": before["journal.jsonl"]}


def test_a_failed_setup_removes_what_it_created_and_nothing_else(tmp_path, monkeypatch):
    def full(spec, out, done):  # a disk that fills while results.csv is written
        (out / "results.csv.tmp").write_text("half a ro")
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(engine, "_write_csv", full)
    spec = claims_sweep("random:0-3:3,2", 2, 2)
    (tmp_path / "keep").write_text("mine\n")
    with pytest.raises(SweepError, match=r"cannot be written \(No space left on device\)"):
        run_sweep(spec, tmp_path / "a" / "b" / "c", client=_FakeClient(ONE_WORKER))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep"]
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(SweepError, match="cannot be written"):
        run_sweep(spec, empty, client=_FakeClient(ONE_WORKER))
    assert list(empty.iterdir()) == []
    resumed = _sweep_folder(tmp_path / "resumed", spec, _line("random:0:3,2"), '{"key": "rand')
    before = {p.name: p.read_bytes() for p in resumed.iterdir()}
    with pytest.warns(SweepWarning), pytest.raises(SweepError, match="cannot be written"):
        run_sweep(spec, resumed, client=_FakeClient(ONE_WORKER), resume=True)
    assert {p.name: p.read_bytes() for p in resumed.iterdir()} == {
        "sweep.json": before["sweep.json"], "journal.jsonl": _line("random:0:3,2").encode()}


def test_workers_short_of_memory_or_absent_leave_nothing(tmp_path):
    spec = grid_sweep({"battery_max": [4]}, horizon=3)
    small = {"tcp://127.0.0.1:2": {"nthreads": 2, "memory_limit": spec.task_memory * 2 - 1}}
    with pytest.raises(SweepError, match=r"worker tcp://127.0.0.1:2 has memory_limit .* for 2 thread"):
        run_sweep(spec, tmp_path / "out", client=_FakeClient(small))
    with pytest.raises(SweepError, match=r"the cluster at tcp://127.0.0.1:1 has no worker"):
        run_sweep(spec, tmp_path / "out", client=_FakeClient({}))
    assert list(tmp_path.iterdir()) == []


# -- 10⁸ tasks: counted, checked, streamed ------------------------------------------------------

def _cli(*args, timeout=30):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    env.pop("DASK_SCHEDULER_ADDRESS", None)
    return subprocess.run([sys.executable, "-m", "survival_em.sweep", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=timeout, env=env)


def test_a_sweep_of_1e8_tasks_is_counted_not_listed(tmp_path):
    """The subprocess timeout is a hang guard only: listing 10⁸ tasks took minutes."""
    args = ["claims", "--models", HUGE, "--horizon", "2", "--out", str(tmp_path / "out")]
    refused = _cli(*args, "--max-memory", "1G")
    assert refused.returncode == 2 and refused.stderr.count("\n") == 1, refused.stderr
    assert "100,000,000 tasks (up to 200,000,000 rows)" in refused.stderr
    assert "more than the 1.0 GiB allowed by `--max-memory`" in refused.stderr
    planned = _cli(*args, "--max-memory", "unlimited", "--plan")
    assert planned.returncode == 0, planned.stderr
    assert "claims: 100,000,000 tasks, 100,000,000 to run" in planned.stdout
    assert f"about {results_memory(10**8, 2) / 2**30:.1f} GiB" in planned.stdout
    assert list(tmp_path.iterdir()) == []


def test_huge_task_lists_are_lazy(tmp_path):
    spec = claims_sweep(HUGE, 2, 2, "C9,C11")
    tasks = spec.tasks
    assert len(tasks) == 10**8 and spec.rows_per_task == 2
    assert tasks[0] == Task("random:0:3,2", {"seed": 0})
    assert tasks[-1] == tasks[10**8 - 1] == Task("random:99999999:3,2", {"seed": 99999999})
    assert tasks.position("random:99999999:3,2") == 10**8 - 1
    assert [t.key for t in tasks[5:8]] == ["random:5:3,2", "random:6:3,2", "random:7:3,2"]
    assert [t.key for t in itertools.islice(tasks, 2)] == ["random:0:3,2", "random:1:3,2"]
    assert list(itertools.islice(engine._batches(tasks, {0: [], 2: []}, 2), 2)) == [
        [(1, tasks[1]), (3, tasks[3])], [(4, tasks[4]), (5, tasks[5])]]
    grid = grid_sweep({"recharge": list(range(100)), "decay": list(range(100)), "width": list(range(1, 101)),
                       "height": list(range(1, 101))}, horizon=2)
    assert len(grid.tasks) == 10**8
    assert grid.tasks[-1].params == {"recharge": 99, "decay": 99, "width": 100, "height": 100}
    assert plan_sweep(spec, tmp_path / "unused", max_memory=math.inf).total == 10**8
    assert list(tmp_path.iterdir()) == []


def test_a_count_past_what_len_can_hold_is_refused():
    with pytest.raises(SweepError, match=r"`--models` gives 100,000,000,000,000,000,000,001 tasks: more"):
        claims_sweep("random:0-100000000000000000000000:3,2", 2, 2)
    with pytest.raises(SweepError, match=r"`--seeds` gives .* tasks"):
        sarsa_sweep(f"0-{MAX_TASKS}", 10)
    assert len(sarsa_sweep(f"1-{MAX_TASKS}", 10).tasks) == MAX_TASKS


def test_a_sweep_of_1e8_tasks_streams_then_resumes(client, tmp_path):
    """Accepted (with max_memory = inf), it starts at once: a few batches made and sent, the
    rest never listed; interrupted, it keeps its rows; resumed, it goes on from them."""
    spec = claims_sweep(HUGE, 2, 2, "C9")
    seen = []

    def stop_after(n):
        def on_result(key, rows):
            seen.append(key)
            if len(seen) >= n:
                raise KeyboardInterrupt
        return on_result

    with pytest.raises(KeyboardInterrupt):
        run_sweep(spec, tmp_path, client=client, batch=2, max_memory=math.inf, on_result=stop_after(3))
    first = read_journal(tmp_path / "journal.jsonl")
    assert 3 <= len(first) < 100
    with pytest.raises(KeyboardInterrupt):
        run_sweep(spec, tmp_path, client=client, batch=2, resume=True, max_memory=math.inf,
                  on_result=stop_after(len(seen) + 3))
    second = read_journal(tmp_path / "journal.jsonl")
    assert set(first) < set(second) and len(second) < 200
    lines = (tmp_path / "journal.jsonl").read_text().splitlines()
    assert len(lines) == len(second)  # no task twice
    with open(tmp_path / "results.csv", newline="") as fh:
        keys = [row[0] for row in csv.reader(fh)][1:]
    assert keys == sorted(second, key=spec.tasks.position)  # a row per task, in the tasks' order


# -- lazy task lists: the same tasks as listing them ---------------------------------------------

def test_lazy_tasks_equal_the_listed_ones_and_invert_their_keys():
    grid = {"poison_factor": [0.25, 0.5], "recharge": [3, 5, 7], "width": [4]}
    listed = [Task(",".join(f"{k}={v!r}" for k, v in zip(grid, point, strict=True)),
                   dict(zip(grid, point, strict=True))) for point in itertools.product(*grid.values())]
    for tasks, expected in [(GridTasks(grid), listed), (as_tasks(listed), listed),
                            (SeedTasks(range(3, 7), "random:{}:4,2"),
                             [Task(f"random:{s}:4,2", {"seed": s}) for s in range(3, 7)]),
                            (GridTasks({}), [Task("", {})])]:
        assert len(tasks) == len(expected) and list(tasks) == expected
        assert [tasks[i] for i in range(-len(expected), 0)] == expected
        assert tasks[::2] == expected[::2] and tasks[1:] == expected[1:]
        for i, t in enumerate(expected):
            assert tasks.position(t.key) == i and t in tasks
        for bad in (len(expected), -len(expected) - 1):
            with pytest.raises(IndexError):
                tasks[bad]
        with pytest.raises(TypeError):
            tasks[1.0]
        with pytest.raises(TypeError):
            tasks[True]
        assert Task("nope", {}) not in tasks and "x" not in tasks and ("a", {}, 1) not in tasks
        assert repr(tasks) == f"<{type(tasks).__name__}: {len(expected):,} tasks>"


@pytest.mark.parametrize("key", [
    "random:7:4,2",  # past the range
    "random:2:4,2", "random:03:4,2", "random:+3:4,2", "random:3:4,3", "random:3:4,2x", "xrandom:3:4,2",
    "random::4,2", "random:٣:4,2", 3, None,
])
def test_keys_of_no_seed_task_have_no_position(key):
    assert SeedTasks(range(3, 7), "random:{}:4,2").position(key) is None


@pytest.mark.parametrize("key", [
    "recharge=3,poison_factor=0.25", "poison_factor=0.25", "poison_factor=0.25,recharge=4",
    "poison_factor=0.3,recharge=3", "poison_factor=0.25,recharge=3,width=4", "poison_factor:0.25,recharge=3",
    "", "poison_factor=0.25,charge=3", 5,
])
def test_keys_of_no_grid_task_have_no_position(key):
    assert GridTasks({"poison_factor": [0.25, 0.5], "recharge": [3, 5]}).position(key) is None


def test_repeated_values_and_keys_are_refused():
    with pytest.raises(SweepError, match=r"`--param recharge`\[2\] is 3: a repeat of \[0\]"):
        grid_sweep([("recharge", [3, 5, 3])], 2)
    with pytest.raises(SweepError, match=r"`--param poison_factor`\[1\] is 0.5: a repeat of \[0\]"):
        grid_sweep({"poison_factor": [0.5, 0.50]}, 2)
    with pytest.raises(SweepError, match=r"`--param scale`\[1\] is \(1, 2\): a comma in a value"):
        GridTasks({"scale": [1.0, (1, 2)]})
    with pytest.raises(SweepError, match=r"task 1 has the key 'a' of task 0"):
        as_tasks([("a", {}), ("a", {"x": 1})])
    with pytest.raises(ValueError, match="expected one"):
        SeedTasks(range(3), "seed")


# -- the journal -----------------------------------------------------------------------------------

def test_a_torn_last_line_is_dropped_with_a_warning_and_run_again(tmp_path):
    spec = claims_sweep("random:0-3:3,2", 2, 2)
    whole = _line("random:0:3,2", [{"seed": 0}]) + _line("random:1:3,2", [{"seed": 1}])
    folder = _sweep_folder(tmp_path / "s", spec, whole, '{"key": "random:2:3,2", "rows": [{"se')
    data = (folder / "journal.jsonl").read_bytes()
    with pytest.warns(SweepWarning, match=r"journal.jsonl` line 3 is cut short .* runs again"):
        assert read_journal(folder / "journal.jsonl") == {"random:0:3,2": [{"seed": 0}],
                                                         "random:1:3,2": [{"seed": 1}]}
    with pytest.warns(SweepWarning, match="line 3"):
        plan = plan_sweep(spec, folder, resume=True)
    assert (plan.resume, sorted(plan.done), plan.journal_bytes) == (True, [0, 1], len(whole))
    assert (folder / "journal.jsonl").read_bytes() == data  # reading changes nothing
    complete_but_unended = _journal(tmp_path / "j", whole, _line("random:3:3,2").rstrip("\n"))
    with pytest.warns(SweepWarning, match="line 3 is cut short"):
        assert len(read_journal(complete_but_unended)) == 2


def test_a_repeated_line_counts_once(tmp_path):
    spec = claims_sweep("random:0-3:3,2", 2, 2)
    a, b = _line("random:0:3,2", [{"seed": 0}]), _line("random:2:3,2", [{"seed": 2}])
    folder = _sweep_folder(tmp_path / "s", spec, a, b, a, a)
    assert read_journal(folder / "journal.jsonl") == {"random:0:3,2": [{"seed": 0}],
                                                      "random:2:3,2": [{"seed": 2}]}
    plan = plan_sweep(spec, folder, resume=True)
    assert plan.done == {0: [{"seed": 0}], 2: [{"seed": 2}]} and plan.journal_bytes == len(a + b + a + a)
    other = _journal(tmp_path / "j", a, b, _line("random:0:3,2", [{"seed": 9}]))
    with pytest.raises(SweepError, match=r"`.*j` line 3 gives other rows for the task 'random:0:3,2' of li"):
        read_journal(other)


@pytest.mark.parametrize("bad", [
    '{"key": "random:1:3,2", "rows": [{"se\n',  # torn, then more lines: corrupt, not torn
    "\n", "[]\n", '"x"\n', '{"key": 5, "rows": []}\n', '{"key": "k", "rows": {}}\n', '{"key": "k"}\n',
    '{"key": "k", "rows": [1]}\n', b"\xff\xfe\n",
])
def test_a_bad_line_before_the_last_names_the_file_and_line(bad, tmp_path):
    path = _journal(tmp_path / "journal.jsonl", _line("random:0:3,2"), bad, _line("random:2:3,2"))
    with pytest.raises(SweepError, match=rf"`{path}` line 2 is not a journal entry"):
        read_journal(path)


def test_journals_read_as_they_are(tmp_path):
    assert read_journal(tmp_path / "absent.jsonl") == {}
    spec = claims_sweep("random:0-3:3,2", 2, 2)
    folder = _sweep_folder(tmp_path / "s", spec)
    (folder / "journal.jsonl").unlink()  # sweep.json alone: killed before the first task ended
    plan = plan_sweep(spec, folder, resume=True)
    assert (plan.resume, plan.done, plan.journal_bytes) == (True, {}, 0)
    long = "{" + "x" * 200 + "\n"
    shown = re.escape(repr(long[:80].encode()))
    with pytest.raises(SweepError, match=rf"line 1 is not a journal entry: {shown}$"):
        read_journal(_journal(tmp_path / "long.jsonl", long))
    assert read_journal(_journal(tmp_path / "empty.jsonl", "")) == {}
    assert read_journal(_journal(tmp_path / "one.jsonl", _line("k", [{"a": 1}]))) == {"k": [{"a": 1}]}
    with pytest.raises(SweepError, match="cannot be read"):
        read_journal(tmp_path)  # a folder


def test_cli_resume_refuses_a_corrupt_journal_in_one_line(tmp_path, capsys):
    spec = claims_sweep("random:0-3:3,2", 2, 2)
    folder = _sweep_folder(tmp_path / "s", spec, _line("random:0:3,2"), "garbage\n", _line("random:1:3,2"))
    assert main([*SMALL, "--out", str(folder), "--resume"]) == 2
    assert f"`{folder / 'journal.jsonl'}` line 2 is not a journal entry" in _one_error_line(capsys)
    stray = _sweep_folder(tmp_path / "t", spec, _line("random:9:3,2"))
    assert main([*SMALL, "--out", str(stray), "--resume"]) == 2
    assert "journal key 'random:9:3,2' is not a task of this sweep" in _one_error_line(capsys)


def test_cli_plan_reports_a_resume_and_warns_in_one_line(tmp_path, capsys):
    spec = claims_sweep("random:0-3:3,2", 2, 2)
    folder = _sweep_folder(tmp_path / "s", spec, _line("random:0:3,2"), _line("random:3:3,2"), '{"k')
    data = (folder / "journal.jsonl").read_bytes()
    assert main([*SMALL, "--out", str(folder), "--resume", "--plan", "--workers", "3", "--batch", "2"]) == 0
    out, err = capsys.readouterr()
    assert out == (f"claims: 4 tasks, 2 to run on a LocalCluster of 3 worker(s), 2 per batch; resumes the "
                   f"sweep in {folder} (2 tasks done); results about "
                   f"{results_memory(4, 2) / 2**10:.1f} KiB in this process\n")
    assert err == f"warning: `{folder / 'journal.jsonl'}` line 3 is cut short (a write was interrupted): " \
                  "dropped, its task runs again\n"
    assert (folder / "journal.jsonl").read_bytes() == data
    assert main([*SMALL, "--out", str(tmp_path / "new"), "--plan", "--scheduler", "tcp://10.0.0.1:8786"]) == 0
    assert capsys.readouterr().out == (
        f"claims: 4 tasks, 4 to run on the cluster at tcp://10.0.0.1:8786, default batches; starts a new "
        f"sweep in {tmp_path / 'new'}; results about {results_memory(4, 2) / 2**10:.1f} KiB in this "
        "process\n")
    assert not (tmp_path / "new").exists()


def test_resume_after_repeated_and_torn_lines_gives_the_same_csv(client, tmp_path):
    spec = claims_sweep("random:0-5:3,2", 2, 2, "C9,C11")
    run_sweep(spec, tmp_path / "full", client=client, plot=False)
    expected = (tmp_path / "full" / "results.csv").read_text()
    lines = (tmp_path / "full" / "journal.jsonl").read_text().splitlines(keepends=True)
    spoilt = _sweep_folder(tmp_path / "spoilt", spec, *lines[:3], lines[0], lines[1], lines[3][:40])
    with pytest.warns(SweepWarning, match="line 6 is cut short"):
        res = run_sweep(spec, spoilt, client=client, resume=True, plot=False)
    assert (res.skipped, res.computed, res.total) == (3, 3, 6)
    assert (spoilt / "results.csv").read_text() == expected
    journal = (spoilt / "journal.jsonl").read_text()
    assert journal.endswith("\n") and len(read_journal(spoilt / "journal.jsonl")) == 6
    assert journal.startswith("".join([*lines[:3], lines[0], lines[1]]))
