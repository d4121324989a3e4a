"""survival_em.load: the reader by suffix or content, format=, and every CLI's --model PATH."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

import survival_em
from survival_em.formats import FormatError, detect_format, load
from survival_em.formats.npz import save_model
from survival_em.rl import groundtruth
from survival_em.verify import cli
from survival_em.worlds.random_models import random_model

DATA = Path(__file__).resolve().parents[1] / "data"


def test_load_is_exported_and_round_trips_npz(tmp_path):
    model = random_model(3, 4, 2)
    save_model(model, tmp_path / "m.npz")
    back = survival_em.load(tmp_path / "m.npz")
    np.testing.assert_array_equal(back.transition_matrix.toarray(),
                                  model.transition_matrix.toarray())


def test_detect_by_suffix_and_by_content(tmp_path):
    assert detect_format(DATA / "tiger.95.POMDP") == "cassandra"
    copy = tmp_path / "tiger.txt"
    shutil.copy(DATA / "tiger.95.POMDP", copy)
    assert detect_format(copy) == "cassandra"
    assert load(copy).n_actions == 3
    save_model(random_model(0, 3, 2), tmp_path / "model.bin")
    assert detect_format(tmp_path / "model.bin") == "npz"
    forced = load(copy, format="cassandra")
    assert forced.metadata["format"] == "cassandra"


def test_load_errors(tmp_path):
    with pytest.raises(FormatError, match=r"no such file"):
        load(tmp_path / "missing.POMDP")
    junk = tmp_path / "junk.dat"
    junk.write_text("hello world\n")
    with pytest.raises(FormatError, match=r"unknown format.*`format=`"):
        load(junk)
    with pytest.raises(FormatError, match=r"`format` is 'xml'"):
        load(junk, format="xml")
    with pytest.raises(FormatError, match=r"unexpected options \[.death_label.\]"):
        load(DATA / "tiger.95.POMDP", death_label="x")


def _bad_pomdp(tmp_path) -> Path:
    path = tmp_path / "bad.POMDP"
    path.write_text("states: 2\nactions: 1\nobservations: 1\nT: 0 : 7 : 0 1.0\n")
    return path


def _cases(tmp_path):
    stormpy = pytest.importorskip("stormpy.examples.files")
    return [
        ([str(_bad_pomdp(tmp_path))], r"line 4: unknown state '7'"),
        ([str(DATA / "1d.noisy.POMDP")], r"--renormalize"),
        ([stormpy.prism_mdp_maze], r"name the death"),
        ([stormpy.prism_mdp_maze, "--death-label", "nope"], r"`death_label` 'nope'"),
        ([str(DATA / "tiger.95.POMDP"), "--format", "drn"], r"not a DRN file"),
        ([str(DATA / "tiger.95.POMDP"), "--death-label", "x"], r"unexpected options"),
    ]


@pytest.mark.parametrize("k", range(6))
def test_every_readers_errors_exit_2_in_verify_and_groundtruth(tmp_path, capsys, k):
    args, message = _cases(tmp_path)[k]
    with pytest.raises(SystemExit) as exc:
        cli.main(["--model", *args[:1], *args[1:]])
    assert exc.value.code == 2
    assert pytest.importorskip("re").search(message, capsys.readouterr().err)
    with pytest.raises(SystemExit) as exc:
        groundtruth.main(["--model", *args, "--horizon", "3", "--out", str(tmp_path / "g.npz")])
    assert exc.value.code == 2


def test_file_options_on_a_builtin_model_exit_2(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["--model", "random:1", "--renormalize"])
    assert exc.value.code == 2
    assert "apply to a model file only" in capsys.readouterr().err


def test_verify_runs_on_a_public_pomdp_file_and_names_it(tmp_path, capsys):
    import json

    report = tmp_path / "r.json"
    assert cli.main(["--model", str(DATA / "tiger.95.POMDP"), "--horizon", "6", "--json",
                     str(report), "--quiet"]) == 0
    data = json.loads(report.read_text())
    assert data["model"]["metadata"]["format"] == "cassandra"
    # the MDP rows are about its hidden-state MDP; Q2, Q3, Q5, Q9-Q11 about the POMDP itself
    assert {r["about"] for r in data["checks"]} == {
        "tiger.95.POMDP", "tiger.95.POMDP (hidden state)",
        "tiger.95.POMDP (hidden state) + built-in example"}
    assert {r["id"] for r in data["checks"] if r["about"] == "tiger.95.POMDP"} == {
        "Q2", "Q3", "Q5", "Q9", "Q10", "Q11"}
