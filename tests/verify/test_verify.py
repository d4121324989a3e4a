"""The verify CLI: exit codes, JSON report, usage errors."""

import json
import subprocess
import sys

import pytest

from survival_em.formats.npz import save_model
from survival_em.verify.cli import main
from survival_em.worlds.random_models import random_model


@pytest.mark.slow
def test_random_model_run_passes_and_writes_json(tmp_path, capsys):
    report = tmp_path / "out" / "report.json"
    code = main(["--model", "random:3:6,3", "--horizon", "8", "--random-models", "3",
                 "--self-check", "--json", str(report)])
    out = capsys.readouterr().out
    assert code == 0, out
    assert "0 failed" in out
    data = json.loads(report.read_text())
    assert data["horizon"] == 8 and data["model"]["n_states"] == 6
    ids = [c["id"] for c in data["checks"]]
    assert {"P1", "P2", "P3", "C9", "R1", "R7"} <= set(ids)
    for check in data["checks"]:
        assert set(check) >= {"id", "statement", "residual", "tolerance", "passed", "finding",
                              "about"}
        assert check["passed"] is True
    assert sorted(p.name for p in report.parent.iterdir()) == ["report.json"]


def test_model_run_has_only_rows_about_the_model_unless_asked(tmp_path, capsys):
    path = save_model(random_model(1, 5, 3), tmp_path / "five.npz")
    report = tmp_path / "r.json"
    assert main(["--model", str(path), "--json", str(report), "--quiet"]) == 0
    rows = json.loads(report.read_text())["checks"]
    ids = {r["id"] for r in rows}
    assert {"P1", "P2", "C1", "C4", "C9"} <= ids
    assert not ids & ({f"R{i}" for i in range(1, 8)} | {"S1", "C3", "C6", "C12"}
                      | {f"Q{i}" for i in range(1, 9)})
    assert all(r["about"].startswith("random_model") for r in rows)
    assert main(["--model", str(path), "--self-check", "--claims", "R1,C1,C3", "--json",
                 str(report), "--quiet"]) == 0
    about = {r["id"]: r["about"] for r in json.loads(report.read_text())["checks"]}
    assert about == {"R1": "tiny random models", "C1": "random_model + tiny random models",
                     "C3": "tiny random models"}


def test_worlds_and_self_checks_run_by_default_only_on_the_paper_grid():
    from survival_em.verify.checks import CheckResult
    from survival_em.verify.cli import _about, _scope, build_parser

    parse = build_parser().parse_args
    assert _scope(parse([])) == (True, True)
    assert _scope(parse(["--model", "random:1"])) == (False, False)
    assert _scope(parse(["--model", "random:1", "--worlds"])) == (False, True)
    assert _scope(parse(["--model", "random:1", "--claims", "Q7,R1"])) == (True, True)
    row = CheckResult("Q7", "x", 0.0, 1e-10, True)
    assert _about(row, "m", False).about == "built-in worlds"



@pytest.mark.slow
def test_saved_model_is_accepted(tmp_path, capsys):
    path = save_model(random_model(5, 4, 2, 3), tmp_path / "m.npz")
    assert main(["--model", str(path), "--horizon", "5", "--random-models", "2", "--quiet"]) == 0
    assert "passed" in capsys.readouterr().out


@pytest.mark.parametrize("argv", [
    ["--horizon", "0"],
    ["--horizon", "ten"],
    ["--model", "random:x"],
    ["--model", "random:1:0,2"],
    ["--model", "/no/such/file.npz"],
    ["--random-models", "-1"],
    ["--no-such-option"],
])
def test_bad_arguments_are_usage_errors(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    assert "usage:" in capsys.readouterr().err


def test_corrupt_model_file_is_a_usage_error(tmp_path, capsys):
    path = tmp_path / "bad.npz"
    path.write_bytes(b"not a model")
    with pytest.raises(SystemExit) as exc:
        main(["--model", str(path)])
    assert exc.value.code == 2
    assert "not a readable survival-em model" in capsys.readouterr().err


@pytest.mark.slow
def test_default_run_on_the_paper_grid_exits_zero():
    # ~110 CPU s (benchmarks/bench_verify.py); 600 s of wall time ran out at load ~13 on 2 cores.
    proc = subprocess.run([sys.executable, "-m", "survival_em.verify", "--quiet"],
                          capture_output=True, text=True, timeout=1800)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert " 0 failed" in proc.stdout


@pytest.mark.slow
@pytest.mark.parametrize("policy_class", ["memoryless", "belief", "fsc:1"])
def test_pomdp_rows_pass_for_each_policy_class(policy_class, capsys):
    code = main(["--model", "random:4:4,2", "--horizon", "4", "--random-models", "2",
                 "--policy-class", policy_class, "--claims", "Q1,Q2,Q3,Q4,Q5,Q6,Q7,Q8", "--quiet"])
    assert code == 0, capsys.readouterr().out


def test_bad_policy_class_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--policy-class", "fsc:0"])
    assert exc.value.code == 2


def test_plot_writes_both_figures(tmp_path, capsys):
    pytest.importorskip("matplotlib")
    code = main(["--model", "random:2:5,2", "--horizon", "6", "--random-models", "2",
                 "--claims", "C4,C5", "--plot", str(tmp_path / "figs"), "--quiet"])
    assert code == 0
    names = sorted(p.name for p in (tmp_path / "figs").iterdir())
    assert names == ["em_history.png", "survival_curves.png"]
    assert all((tmp_path / "figs" / n).stat().st_size > 1000 for n in names)


def test_every_claim_of_the_ledger_has_its_proof_file_and_a_row():
    from pathlib import Path

    from survival_em.verify.claims import CLAIMS
    from survival_em.verify.cli import KNOWN_IDS

    root = Path(__file__).resolve().parents[2]
    for claim in CLAIMS.values():
        assert (root / claim.proof).is_file(), claim.proof
        assert claim.id in KNOWN_IDS
        assert claim.id in (root / "proofs" / "README.md").read_text()


def test_timings_name_each_row_once_and_add_up(tmp_path, capsys):
    """--timings: every row of the table is produced by exactly one timed stage, the stages'
    seconds are non-negative, and they add up to no more than the run's elapsed time."""
    report = tmp_path / "r.json"
    assert main(["--model", "random:1", "--horizon", "4", "--timings", "--json", str(report)]) == 0
    out = capsys.readouterr().out
    assert "stages in all" in out and "whole run" in out
    data = json.loads(report.read_text())
    produced = [rid for stage in data["timings"] for rid in stage["rows"]]
    assert sorted(produced) == sorted(c["id"] for c in data["checks"])
    assert all(s["wall_s"] >= 0 and s["cpu_s"] >= 0 for s in data["timings"])
    assert all(not s["rows"] for s in data["timings"] if s["shared"])
    assert sum(s["wall_s"] for s in data["timings"]) <= data["elapsed_s"]
