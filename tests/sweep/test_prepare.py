"""plan_sweep, _check_out and _prepare without a cluster, found by mutation testing (issue 24,
item 6): the folder a new sweep creates is the one a resume accepts, a resume leaves sweep.json
byte for byte and rebuilds results.csv from the journal, and every refusal of ``--out`` names
the folder. Each test runs in milliseconds (the cluster tests cover the same code end to end)."""

from __future__ import annotations

import csv
import json

import pytest

from survival_em.sweep import engine
from survival_em.sweep.engine import _prepare, plan_sweep
from survival_em.sweep.tasks import SweepError, claims_sweep

SPEC = claims_sweep("random:0-3:3,2", 2, 2)
META = {"kind": "claims", "config": {"models": "random:0-3:3,2", "sizes": [3, 2], "horizon": 2,
                                     "iterations": 2, "claims": ["C9", "C11"]}}
ROW = {"model": "random:1:3,2", "seed": 1, "claim": "C9", "verdict": "holds", "residual": 0.0,
       "value": -1.5, "message": ""}


def _line(key: str, rows=()) -> str:
    return json.dumps({"key": key, "rows": list(rows)}) + "\n"


def test_a_new_sweep_creates_the_folder_that_a_resume_accepts(tmp_path):
    out = tmp_path / "a" / "b"
    plan = plan_sweep(SPEC, out)
    assert (plan.out_dir, plan.resume, plan.done, plan.journal_bytes) == (out, False, {}, 0)
    assert not (tmp_path / "a").exists()                          # planning creates nothing
    _prepare(SPEC, plan)
    assert sorted(p.name for p in out.iterdir()) == ["journal.jsonl", "results.csv", "sweep.json"]
    assert json.loads((out / "sweep.json").read_text()) == META
    assert (out / "sweep.json").read_text() == json.dumps(META, indent=2) + "\n"
    assert (out / "journal.jsonl").read_bytes() == b""
    assert (out / "results.csv").read_text() == "model,seed,claim,verdict,residual,value,message\n"
    with pytest.raises(SweepError) as info:
        plan_sweep(SPEC, out)                                     # resume is off by default
    assert str(info.value) == (f"`--out` {str(out)!r} holds a sweep already: pass --resume to finish it, "
                               "or another directory")
    again = plan_sweep(SPEC, out, resume=True)
    assert (again.resume, again.done, again.journal_bytes) == (True, {}, 0)


def test_an_empty_folder_is_a_new_sweep(tmp_path):
    plan = plan_sweep(SPEC, tmp_path)
    assert (plan.out_dir, plan.resume, plan.done, plan.journal_bytes) == (tmp_path, False, {}, 0)


def test_a_resume_keeps_sweep_json_and_rebuilds_the_csv_from_the_journal(tmp_path):
    (tmp_path / "sweep.json").write_text(json.dumps(META))       # compact: a rewrite would show
    journal = _line("random:1:3,2", [ROW]) + '{"key": "rand'     # a torn last line
    (tmp_path / "journal.jsonl").write_text(journal)
    (tmp_path / "results.csv").write_text("model,seed\nhalf a r")
    with pytest.warns(engine.SweepWarning):
        plan = plan_sweep(SPEC, tmp_path, resume=True)
    assert plan.resume and plan.done == {1: [ROW]} and plan.journal_bytes == len(_line("random:1:3,2", [ROW]))
    _prepare(SPEC, plan)
    assert (tmp_path / "sweep.json").read_text() == json.dumps(META)
    assert (tmp_path / "journal.jsonl").read_text() == _line("random:1:3,2", [ROW])   # the torn line cut
    with open(tmp_path / "results.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert rows == [{k: str(v) for k, v in ROW.items()}]


@pytest.mark.parametrize(("files", "resume", "message"), [
    ({"results.csv": "x\n"}, False,
     "holds results.csv but no sweep.json: not a sweep's folder; choose another"),
    ({"journal.jsonl": ""}, True, "holds journal.jsonl but no sweep.json: not this sweep"),
    ({"sweep.json": json.dumps({"kind": "grid", "config": {}}), "journal.jsonl": ""}, True,
     "holds another sweep ({'kind': 'grid', 'config': {}}), not " + str(META)),
    ({"sweep.json": json.dumps(META), "journal.jsonl": _line("random:9:3,2")}, True,
     ": journal key 'random:9:3,2' is not a task of this sweep"),
])
def test_each_refusal_of_the_folder_names_it(files, resume, message, tmp_path):
    for name, text in files.items():
        (tmp_path / name).write_text(text)
    with pytest.raises(SweepError) as info:
        plan_sweep(SPEC, tmp_path, resume=resume)
    sep = "" if message.startswith(":") else " "
    assert str(info.value) == f"`--out` {str(tmp_path)!r}{sep}{message}"


def test_an_unreadable_sweep_json_and_an_empty_out_are_named(tmp_path):
    (tmp_path / "sweep.json").write_text("{not json")
    with pytest.raises(SweepError) as info:
        plan_sweep(SPEC, tmp_path, resume=True)
    assert str(info.value).startswith(f"`{tmp_path / 'sweep.json'}` cannot be read as JSON (")
    assert "Expecting property name enclosed in double quotes" in str(info.value)
    for empty in ("", None):
        with pytest.raises(SweepError) as info:
            plan_sweep(SPEC, empty)
        assert str(info.value) == "`--out` is empty: expected a folder"


def test_counts_and_a_cluster_are_checked_before_the_folder(tmp_path):
    with pytest.raises(SweepError, match=r"^`--workers` is 0: expected an integer >= 1"):
        plan_sweep(SPEC, tmp_path / "o", workers=0)
    with pytest.raises(SweepError) as info:
        plan_sweep(SPEC, tmp_path / "o", scheduler="tcp://10.0.0.1:8786", workers=2)
    assert str(info.value) == "`--workers` is 2: a running cluster (tcp://10.0.0.1:8786) has its own"
    assert list(tmp_path.iterdir()) == []


def test_a_setup_error_without_an_errno_names_its_text_and_leaves_nothing(tmp_path, monkeypatch):
    def broken(spec, out, done):
        raise OSError("the disk went away")

    monkeypatch.setattr(engine, "_write_csv", broken)
    out = tmp_path / "o"
    with pytest.raises(SweepError) as info:
        _prepare(SPEC, plan_sweep(SPEC, out))
    assert str(info.value) == f"`--out` {str(out)!r} cannot be written (the disk went away)"
    assert list(tmp_path.iterdir()) == []


def test_a_failure_after_results_csv_was_written_removes_it_too(tmp_path, monkeypatch):
    def late(spec, out, done):                       # results.csv written, then the disk fills
        (out / "results.csv").write_text("model,seed\n")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(engine, "_write_csv", late)
    out = tmp_path / "o"
    with pytest.raises(SweepError, match=r"cannot be written \(No space left on device\)$"):
        _prepare(SPEC, plan_sweep(SPEC, out))
    assert list(tmp_path.iterdir()) == []
