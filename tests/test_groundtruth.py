"""The ground-truth export: files readable with numpy and json alone, a stable model hash,
the CLI's exit codes and atomic writes."""

from __future__ import annotations

import hashlib
import json
import math
import subprocess
import sys

import numpy as np
import pytest
from numpy.testing import assert_allclose

from survival_em import evaluate, survival_dp, value_iteration
from survival_em.grid import paper_grid
from survival_em.groundtruth import (
    FORMAT,
    GroundTruthFileError,
    main,
    model_hash,
    read_ground_truth,
    write_ground_truth,
)
from survival_em.io import load_model, save_model
from survival_em.random_models import random_model
from survival_em.scoring import ground_truth

POLICY_NAMES = ("vi_finite", "vi_discounted", "survival_dp", "uniform")


@pytest.fixture(scope="module")
def small_grid():
    return paper_grid(width=2, height=2, battery_max=12, battery_start=8, optimum=8, scale=40,
                      recharge=3, battery_bins=4)


@pytest.fixture(scope="module")
def written(tmp_path_factory, small_grid):
    path = tmp_path_factory.mktemp("gt") / "grid.npz"
    write_ground_truth(small_grid, 9, path, 0.9, source="small grid")
    return path


def _read_without_survival_em(path):
    """What another tool does: numpy, json and hashlib only."""
    with np.load(path, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    header = json.loads(arrays.pop("header").tobytes().decode("utf-8"))
    with open(str(path) + ".json", encoding="utf-8") as fh:
        sidecar = json.load(fh)
    with open(path, "rb") as fh:
        file_hash = hashlib.sha256(fh.read()).hexdigest()
    return header, arrays, sidecar, file_hash


def test_the_files_read_back_with_numpy_and_json_alone(written, small_grid):
    header, arrays, sidecar, file_hash = _read_without_survival_em(written)
    assert header["format"] == FORMAT and header["version"] == 1
    assert header["horizon"] == 9 and header["discount"] == 0.9
    assert sidecar["npz"] == {"file": written.name, "bytes": written.stat().st_size,
                              "sha256": file_hash}
    assert {k: v for k, v in sidecar.items() if k != "npz"} == header
    # every array is described with its shape and dtype, and nothing else is stored
    assert set(arrays) == set(header["arrays"])
    for key, spec in header["arrays"].items():
        assert list(arrays[key].shape) == spec["shape"] and arrays[key].dtype.str == spec["dtype"]
        assert spec["description"]
    n_s, horizon = small_grid.n_states, 9
    assert arrays["vi_finite_policy"].shape == (horizon, n_s)
    assert arrays["vi_finite_policy"].dtype == np.int8
    assert arrays["survival_dp_policy"].shape == (horizon, n_s)
    assert arrays["vi_discounted_policy"].shape == (n_s,)
    model = header["model"]
    assert (model["n_states"], model["n_actions"], model["n_observations"]) == (
        n_s, small_grid.n_actions, small_grid.n_observations)
    assert model["metadata"] == small_grid.metadata and model["source"] == "small grid"
    assert model["hash"]["algorithm"] == "sha256" and len(model["hash"]["value"]) == 64
    assert header["library"]["name"] == "survival-em" and header["created"].endswith("+00:00")
    assert header["policies"]["best_memoryless"] is None
    assert not any(k.startswith("best_memoryless") for k in arrays)
    for name in POLICY_NAMES:
        values = header["policies"][name]["values"]
        curve = arrays[f"{name}_survival_curve"]
        assert curve.shape == (horizon + 1,) and curve[0] == 1.0
        assert_allclose(values["survival_probability"], curve[-1], rtol=1e-12)
        assert_allclose(values["log_survival"], arrays[f"{name}_log_survival_curve"][-1], rtol=1e-14)
        assert_allclose(values["mean_lifetime"], curve[1:].sum(), rtol=1e-12)
        assert set(header["policies"][name]["arrays"]) <= set(arrays)
    optimum = header["optimum"]
    assert_allclose(header["policies"]["vi_finite"]["values"]["expected_log_reward"],
                    optimum["max_expected_log_reward"], atol=1e-10)
    assert_allclose(header["policies"]["survival_dp"]["values"]["log_survival"],
                    optimum["max_log_survival"], atol=1e-10)
    assert_allclose(header["policies"]["vi_discounted"]["values"]["discounted_value"],
                    optimum["max_discounted_value"], atol=2e-10)
    assert header["policies"]["vi_discounted"]["values"]["discounted_horizon"] is None
    assert header["policies"]["vi_finite"]["values"]["discounted_horizon"] == horizon


def test_the_exported_policies_and_values_are_the_planners(written, small_grid):
    data = read_ground_truth(written)
    arrays, header = data["arrays"], data["header"]
    vi, dp = value_iteration(small_grid, 9), survival_dp(small_grid, 9)
    vd = value_iteration(small_grid, discount=0.9)
    assert np.array_equal(arrays["vi_finite_policy"], vi.policy.table)
    assert np.array_equal(arrays["survival_dp_policy"], dp.policy.table)
    assert np.array_equal(arrays["vi_discounted_policy"], vd.policy.table)
    assert np.array_equal(arrays["vi_finite_state_values"], vi.state_values)
    assert np.array_equal(arrays["survival_dp_state_log_survival"], dp.state_log_survival)
    ev = evaluate(small_grid, dp.policy, 9)
    assert np.array_equal(arrays["survival_dp_survival_curve"], ev.survival_curve)
    assert header["policies"]["survival_dp"]["values"]["log_survival"] == ev.log_survival
    assert header["policies"]["survival_dp"]["values"]["median_lifetime"] == ev.median_lifetime


def test_the_model_hash_follows_the_documented_recipe(tmp_path, small_grid):
    path = save_model(small_grid, tmp_path / "m.npz")
    with np.load(path, allow_pickle=False) as npz:
        digest = hashlib.sha256()
        for name, key, dtype in [
            ("transition_matrix.data", "tm_data", "<f8"),
            ("transition_matrix.indices", "tm_indices", "<i8"),
            ("transition_matrix.indptr", "tm_indptr", "<i8"),
            ("survival", "survival", "<f8"),
            ("initial", "initial", "<f8"),
            ("observations.data", "obs_data", "<f8"),
            ("observations.indices", "obs_indices", "<i8"),
            ("observations.indptr", "obs_indptr", "<i8"),
        ]:
            a = npz[key].astype(dtype)
            digest.update(f"{name} {dtype} {','.join(map(str, a.shape))}\n".encode("ascii"))
            digest.update(a.tobytes())
    assert model_hash(small_grid) == digest.hexdigest()
    observed = random_model(2, 4, 2)
    digest = hashlib.sha256()
    for name, arr, dtype in [("transition_matrix.data", observed.transition_matrix.data, "<f8"),
                             ("transition_matrix.indices", observed.transition_matrix.indices, "<i8"),
                             ("transition_matrix.indptr", observed.transition_matrix.indptr, "<i8"),
                             ("survival", observed.survival, "<f8"),
                             ("initial", observed.initial, "<f8")]:
        a = np.asarray(arr).astype(dtype)
        digest.update(f"{name} {dtype} {','.join(map(str, a.shape))}\n".encode("ascii"))
        digest.update(a.tobytes())
    digest.update(b"observations none\n")
    assert model_hash(observed) == digest.hexdigest()


def test_the_model_hash_is_stable_and_tells_models_apart(tmp_path, small_grid):
    again = paper_grid(width=2, height=2, battery_max=12, battery_start=8, optimum=8, scale=40,
                       recharge=3, battery_bins=4)
    assert model_hash(again) == model_hash(small_grid)
    assert model_hash(load_model(save_model(small_grid, tmp_path / "m.npz"))) == model_hash(small_grid)
    other = paper_grid(width=2, height=2, battery_max=12, battery_start=8, optimum=8, scale=40,
                       recharge=3, battery_bins=4, b_drift=0.02)
    assert model_hash(other) != model_hash(small_grid)
    assert model_hash(random_model(1, 4, 2)) != model_hash(random_model(2, 4, 2))


def test_a_precomputed_ground_truth_is_written_identically(tmp_path):
    model = random_model(6, 5, 3, 2)
    gt = ground_truth(model, 4, 0.8)
    a, b = tmp_path / "a.npz", tmp_path / "b.npz"
    write_ground_truth(model, 4, a, 0.8)
    write_ground_truth(model, 4, b, 0.8, truth=gt)
    ra, rb = read_ground_truth(a), read_ground_truth(b)
    for key in ra["arrays"]:
        assert np.array_equal(ra["arrays"][key], rb["arrays"][key])
    assert ra["header"]["policies"] == rb["header"]["policies"]


def test_cli_writes_the_files_and_exits_zero(tmp_path, capsys):
    out = tmp_path / "gt.npz"
    assert main(["--model", "random:3", "--horizon", "4", "--discount", "0.9", "--out", str(out)]) == 0
    assert "vi_finite" in capsys.readouterr().out
    header = read_ground_truth(out)["header"]
    assert header["model"]["source"] == "random:3:5,3" and header["horizon"] == 4
    assert sorted(p.name for p in tmp_path.iterdir()) == ["gt.npz", "gt.npz.json"]
    proc = subprocess.run([sys.executable, "-m", "survival_em.groundtruth", "--model", "random:4:3,2",
                           "--horizon", "3", "--out", str(tmp_path / "x.npz"), "--quiet"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == ""


def test_cli_on_a_saved_model_file(tmp_path):
    model = random_model(8, 4, 2, 3)
    src = save_model(model, tmp_path / "model.npz")
    out = tmp_path / "gt.npz"
    assert main(["--model", str(src), "--horizon", "3", "--out", str(out), "--quiet"]) == 0
    assert read_ground_truth(out)["header"]["model"]["hash"]["value"] == model_hash(model)


@pytest.mark.parametrize("argv, message", [
    (["--model", "random:1", "--horizon", "0", "--out", "{d}/a.npz"], "expected >= 1"),
    (["--model", "random:1", "--horizon", "x", "--out", "{d}/a.npz"], "expected an integer"),
    (["--model", "random:1", "--horizon", "3", "--discount", "1.5", "--out", "{d}/a.npz"],
     "expected 0 < γ < 1"),
    (["--model", "random:1", "--horizon", "3", "--discount", "nan", "--out", "{d}/a.npz"],
     "expected 0 < γ < 1"),
    (["--model", "random:1", "--horizon", "3"], "--out"),
    (["--model", "random:1", "--out", "{d}/a.npz"], "--horizon"),
    (["--model", "nonsense", "--horizon", "3", "--out", "{d}/a.npz"], "not 'paper-grid'"),
    (["--model", "random:1", "--horizon", "3", "--out", "{d}/missing/a.npz"], "does not exist"),
    (["--model", "random:1", "--horizon", "3", "--out", "{d}"], "is a folder"),
    (["--model", "{d}/bad.npz", "--horizon", "3", "--out", "{d}/a.npz"], "not a readable"),
])
def test_cli_bad_usage_exits_2(tmp_path, capsys, argv, message):
    (tmp_path / "bad.npz").write_bytes(b"not a model")
    with pytest.raises(SystemExit) as exc:
        main([a.format(d=tmp_path) for a in argv])
    assert exc.value.code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "a.npz").exists()


def test_cli_bad_usage_exit_status_of_the_process(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "survival_em.groundtruth", "--horizon", "-2",
                           "--out", str(tmp_path / "a.npz")], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 2 and "usage:" in proc.stderr


def test_writes_are_atomic_and_leave_no_temporary_files(tmp_path, monkeypatch):
    model = random_model(9, 4, 2)
    out = tmp_path / "gt.npz"
    write_ground_truth(model, 3, out)
    before = out.read_bytes(), (tmp_path / "gt.npz.json").read_bytes()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["gt.npz", "gt.npz.json"]

    def boom(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez_compressed", boom)
    with pytest.raises(OSError, match="disk full"):
        write_ground_truth(model, 5, out)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["gt.npz", "gt.npz.json"]
    assert (out.read_bytes(), (tmp_path / "gt.npz.json").read_bytes()) == before
    read_ground_truth(out)


def test_reading_detects_corrupt_and_inconsistent_files(tmp_path):
    model = random_model(9, 4, 2)
    out = tmp_path / "gt.npz"
    write_ground_truth(model, 3, out)
    other = tmp_path / "other.npz"
    write_ground_truth(model, 4, other)
    # a sidecar left from another write: the recorded SHA-256 does not match
    (tmp_path / "gt.npz.json").write_bytes((tmp_path / "other.npz.json").read_bytes())
    with pytest.raises(GroundTruthFileError, match="SHA-256"):
        read_ground_truth(out)
    (tmp_path / "gt.npz.json").unlink()
    assert read_ground_truth(out)["header"]["horizon"] == 3  # the .npz alone is self-describing
    truncated = tmp_path / "t.npz"
    truncated.write_bytes(out.read_bytes()[:200])
    with pytest.raises(GroundTruthFileError, match="not a readable"):
        read_ground_truth(truncated)
    with pytest.raises(GroundTruthFileError, match="does not exist"):
        read_ground_truth(tmp_path / "nothing.npz")
    model_file = save_model(model, tmp_path / "model.npz")
    with pytest.raises(GroundTruthFileError, match="format"):
        read_ground_truth(model_file)


def test_header_numbers_round_trip_bit_for_bit(written):
    data = read_ground_truth(written)
    for name in POLICY_NAMES:
        values = data["header"]["policies"][name]["values"]
        assert values["log_survival"] == float(data["arrays"][f"{name}_log_survival_curve"][-1])
        assert math.isfinite(values["discounted_value"])
