"""Issue 10's command-line bullets: every output path and the memory estimate are checked before
any work (exit 2, never 1 for a bad path), a failed figure keeps the JSON, and the exit codes of
``python -m survival_em.verify`` mean 0 all pass, 1 a claim failed, 2 bad usage or bad input."""

import json
from types import SimpleNamespace

import pytest

from survival_em.core.resources import (
    MemoryLimitError,
    check_memory,
    estimate_run_memory,
    format_bytes,
    parse_size,
)
from survival_em.formats.npz import save_model
from survival_em.rl import bench, groundtruth
from survival_em.verify import cli
from survival_em.verify.checks import CheckResult
from survival_em.worlds.catalog import ModelSpecError, load_model_spec, parse_model_spec
from survival_em.worlds.random_models import random_model


@pytest.fixture
def no_work(monkeypatch):
    """Fail the test if a run starts: the checks must come first."""
    def started(*args, **kwargs):
        raise AssertionError("work started before the input was checked")
    monkeypatch.setattr(cli, "_run", started)
    monkeypatch.setattr(groundtruth, "ground_truth", started)
    monkeypatch.setattr(bench, "run_experiment", started)


def _exit_code(fn, argv):
    try:
        return fn(argv)
    except SystemExit as exc:
        return exc.code


def _bad_outputs(tmp_path):
    a_file = tmp_path / "file.txt"
    a_file.write_text("x")
    return a_file


@pytest.mark.parametrize("option, which", [
    ("--json", "folder"), ("--json", "under-file"), ("--plot", "file"), ("--plot", "under-file"),
])
def test_verify_output_paths_are_checked_first(tmp_path, no_work, capsys, option, which):
    a_file = _bad_outputs(tmp_path)
    path = {"folder": tmp_path, "file": a_file, "under-file": a_file / "sub" / "x"}[which]
    assert _exit_code(cli.main, ["--model", "random:1", option, str(path)]) == 2
    assert f"`{option}`" in capsys.readouterr().err


@pytest.mark.parametrize("spec, match", [
    ("random:-1", "expected SEED >= 0"), ("random:1:0,3", "each >= 1"), ("random:1:2", "S,A or S,A,O"),
    ("random:1:100000,3", "needs about 447.3 GiB"), ("nowhere.npz", "an existing model file"),
])
def test_verify_bad_model_specs_exit_2(no_work, capsys, spec, match):
    assert _exit_code(cli.main, ["--model", spec]) == 2
    assert match in capsys.readouterr().err


def test_verify_memory_estimate_refuses_before_work(no_work, capsys):
    # the build fits 260 MiB (256 MiB baseline + 120 KiB); T·S·A = 225,000 entries do not
    assert _exit_code(cli.main, ["--model", "random:1:50,3", "--horizon", "1500",
                                 "--max-memory", "260M"]) == 2
    err = capsys.readouterr().err
    assert "`--horizon` 1500" in err and "260.0 MiB allowed by `--max-memory`" in err


@pytest.mark.parametrize("size", ["abc", "0", "-5G", "1.5X"])
def test_bad_max_memory(no_work, size):
    assert _exit_code(cli.main, ["--max-memory", size]) == 2


def test_parse_size_and_format():
    assert parse_size("8G") == 8 * 2**30 and parse_size("512m") == 512 * 2**20
    assert parse_size("1.5GiB") == 1.5 * 2**30 and parse_size("unlimited") == float("inf")
    assert format_bytes(3 * 2**30) == "3.0 GiB"


def test_estimate_grows_with_the_horizon_and_the_check_names_it():
    a = estimate_run_memory(100, 3, 10, 1000)
    b = estimate_run_memory(100, 3, 20, 1000)
    assert b.bytes - a.bytes == 10 * 100 * (3 * 40 + 16)  # from the documented coefficients
    with pytest.raises(MemoryLimitError, match="needs about"):
        check_memory(b, 1000.0, "run")
    check_memory(b, float("inf"), "run")  # 'unlimited' insists


def test_the_grid_at_horizon_1500_is_refused_up_front():
    """Once 14 minutes of work, then a failed 11 GiB allocation: the estimate for the default grid
    (S = 196,344, A = 5, nnz = 8,900,928, O = S) at T = 1500 exceeds that single (T, S, A) table
    and a machine of 32 GiB, so `verify` exits 2 before starting."""
    est = estimate_run_memory(196_344, 5, 1500, 8_900_928, 196_344)
    one_table = 1500 * 196_344 * 5 * 8
    assert est.bytes > one_table > 10.9 * 2**30  # the table that failed: 10.97 GiB
    with pytest.raises(MemoryLimitError, match="needs about 60.0 GiB"):
        check_memory(est, 32 * 2**30, "`--horizon` 1500 on the grid")


def test_random_build_budget_in_the_library():
    kind, opts = parse_model_spec("random:1:100000,3")
    with pytest.raises(MemoryLimitError):
        load_model_spec(kind, opts)
    with pytest.raises(ModelSpecError):
        parse_model_spec("random:-1")


def _fake_run(passed: bool):
    def run(args, model, say=None, timings=None):
        row = CheckResult("C1", "a claim", 0.0 if passed else 1.0, 0.5, passed, False, {})
        return [row], SimpleNamespace(soft=None, posterior=None, base=None)
    return run


@pytest.mark.parametrize("passed, code", [(True, 0), (False, 1)])
def test_exit_codes_0_and_1(monkeypatch, tmp_path, passed, code):
    monkeypatch.setattr(cli, "_run", _fake_run(passed))
    report = tmp_path / "r.json"
    assert cli.main(["--model", "random:1", "--quiet", "--json", str(report)]) == code
    assert json.loads(report.read_text())["checks"][0]["passed"] is passed


def test_a_failing_figure_keeps_the_json_and_exits_2(monkeypatch, tmp_path, capsys):
    pytest.importorskip("matplotlib")
    monkeypatch.setattr(cli, "_run", _fake_run(True))

    def broken(directory, main):
        raise OSError(28, "No space left on device")
    monkeypatch.setattr(cli, "_plots", broken)
    report = tmp_path / "r.json"
    code = cli.main(["--model", "random:1", "--quiet", "--json", str(report),
                     "--plot", str(tmp_path / "fig")])
    assert code == 2
    data = json.loads(report.read_text())
    assert data["checks"][0]["id"] == "C1" and "No space left" in data["output_errors"][0]
    assert "`--plot`" in capsys.readouterr().err


def test_a_corrupt_model_file_exits_2(tmp_path, no_work, capsys):
    path = tmp_path / "m.npz"
    path.write_bytes(b"PK\x03\x04 not really")
    assert _exit_code(cli.main, ["--model", str(path)]) == 2


# -- groundtruth and bench -----------------------------------------------------------------------
@pytest.mark.parametrize("which", ["out-folder", "sidecar-folder", "missing-folder"])
def test_groundtruth_outputs_checked_first(tmp_path, no_work, capsys, which):
    out = {"out-folder": tmp_path, "sidecar-folder": tmp_path / "g.npz",
           "missing-folder": tmp_path / "no" / "g.npz"}[which]
    if which == "sidecar-folder":
        (tmp_path / "g.npz.json").mkdir()
    assert _exit_code(groundtruth.main, ["--model", "random:1", "--horizon", "3", "--out", str(out)]) == 2
    assert "`--out`" in capsys.readouterr().err


def test_groundtruth_memory_and_model_checked_first(tmp_path, no_work, capsys):
    out = str(tmp_path / "g.npz")
    assert _exit_code(groundtruth.main, ["--model", "random:1", "--horizon", "100000", "--out", out,
                                         "--max-memory", "10M"]) == 2
    assert "needs about" in capsys.readouterr().err
    assert _exit_code(groundtruth.main, ["--model", "random:-1", "--horizon", "3", "--out", out]) == 2
    src = save_model(random_model(0, 3, 2), tmp_path / "m.npz")
    src.write_bytes(src.read_bytes()[:50])
    assert _exit_code(groundtruth.main, ["--model", str(src), "--horizon", "3", "--out", out]) == 2


def test_bench_out_checked_before_training(tmp_path, no_work, capsys):
    a_file = _bad_outputs(tmp_path)
    for out in (a_file, a_file / "sub"):
        code = bench.main(["sarsa", "--episodes", "1", "--seed", "0", "--out", str(out),
                           "--grid", "width=2,height=2,battery_max=4,battery_start=2,optimum=2"])
        assert code == 2
        assert "`--out`" in capsys.readouterr().err


def test_bench_memory_checked_before_training(tmp_path, no_work, capsys):
    code = bench.main(["sarsa", "--episodes", "1", "--seed", "0", "--out", str(tmp_path / "o"),
                       "--grid", "width=2,height=2,battery_max=4,battery_start=2,optimum=2",
                       "--max-memory", "1K"])
    assert code == 2 and "`--exact-horizon`" in capsys.readouterr().err
