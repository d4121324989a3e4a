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

from survival_em import evaluate, observation_policy, survival_dp, value_iteration
from survival_em.formats.npz import load_model, save_model
from survival_em.mdp.discounted import DEFAULT_DISCOUNT, discounted_value
from survival_em.pomdp.gradient_em import gradient_em
from survival_em.pomdp.memoryless import best_deterministic_memoryless
from survival_em.rl.groundtruth import main
from survival_em.rl.groundtruth_file import (
    FORMAT,
    GroundTruthFileError,
    model_hash,
    read_ground_truth,
    write_ground_truth,
)
from survival_em.rl.reference import ground_truth, with_best_memoryless
from survival_em.worlds.grid import paper_grid
from survival_em.worlds.random_models import random_model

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
    mdp = small_grid.fully_observed()  # the reference is the fully observed optimum
    vi, dp = value_iteration(mdp, 9), survival_dp(mdp, 9)
    vd = value_iteration(mdp, discount=0.9)
    assert np.array_equal(arrays["vi_finite_policy"], vi.policy.table)
    assert np.array_equal(arrays["survival_dp_policy"], dp.policy.table)
    # The discounted policy comes from modified policy iteration, not from value_iteration:
    # both are greedy for the discounted optimum, so they agree wherever the best action leads
    # by more than the solvers' tolerance, and the export is optimal to it everywhere.
    q = (small_grid.reward + 0.9 * (small_grid.transition_matrix @ vd.state_values)
         .reshape(small_grid.n_states, small_grid.n_actions))
    exported = arrays["vi_discounted_policy"]
    chosen = q[np.arange(small_grid.n_states), exported]
    assert np.all(chosen >= q.max(axis=1) - 1e-9)
    top2 = np.sort(q, axis=1)[:, -2:]
    clear = top2[:, 1] - top2[:, 0] > 1e-9
    assert clear.mean() >= 0.4  # the comparison below is not vacuous (half the states tie)
    assert np.array_equal(exported[clear], vd.policy.table[clear])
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
    proc = subprocess.run([sys.executable, "-m", "survival_em.rl.groundtruth", "--model", "random:4:3,2",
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
    proc = subprocess.run([sys.executable, "-m", "survival_em.rl.groundtruth", "--horizon", "-2",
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


# -- the best memoryless policy found ------------------------------------------------------------
MEMORYLESS_MODEL = ["--model", "random:3:4,2,3", "--horizon", "5", "--discount", "0.9"]


@pytest.fixture(scope="module")
def memoryless_em_file(tmp_path_factory):
    out = tmp_path_factory.mktemp("gt_memoryless") / "em.npz"
    assert main([*MEMORYLESS_MODEL, "--memoryless-em", "2", "--memoryless-method", "gradient-em",
                 "--out", str(out), "--quiet"]) == 0
    return out


def _check_best_memoryless(path, model, horizon, gamma):
    """The stored best memoryless policy read with numpy/json/hashlib; its values re-evaluated."""
    header, arrays, sidecar, file_hash = _read_without_survival_em(path)
    assert sidecar["npz"]["sha256"] == file_hash and sidecar["npz"]["bytes"] == path.stat().st_size
    assert {k: v for k, v in sidecar.items() if k != "npz"} == header
    assert header["model"]["hash"]["value"] == model_hash(model)
    assert set(arrays) == set(header["arrays"])
    entry = header["policies"]["best_memoryless"]
    assert entry["arrays"] == ["best_memoryless_policy", "best_memoryless_survival_curve",
                               "best_memoryless_log_survival_curve"]
    assert set(entry["values"]) == set(header["policies"]["uniform"]["values"])
    assert entry["description"] and entry["method"]
    probs = arrays["best_memoryless_policy"]
    assert probs.shape == (model.n_observations, model.n_actions) and probs.dtype == np.float64
    assert header["arrays"]["best_memoryless_policy"]["dtype"] == "<f8"
    policy = observation_policy(model, probs)
    ev = evaluate(model, policy, horizon)
    values = entry["values"]
    assert_allclose(values["expected_log_reward"], ev.expected_log_reward, rtol=0, atol=1e-12)
    assert_allclose(values["log_survival"], ev.log_survival, rtol=0, atol=1e-12)
    assert_allclose(values["survival_probability"], math.exp(ev.log_survival), rtol=0, atol=1e-12)
    assert_allclose(values["mean_lifetime"], ev.mean_lifetime, rtol=0, atol=1e-12)
    assert values["median_lifetime"] == ev.median_lifetime
    assert values["discounted_horizon"] is None
    assert_allclose(values["discounted_value"], discounted_value(model, policy, gamma).value,
                    rtol=0, atol=1e-12)
    assert_allclose(arrays["best_memoryless_survival_curve"], ev.survival_curve, rtol=0, atol=1e-12)
    assert_allclose(arrays["best_memoryless_log_survival_curve"], ev.log_survival_curve, rtol=0,
                    atol=1e-12)
    optimum = header["optimum"]
    assert values["expected_log_reward"] <= optimum["max_expected_log_reward"] + 1e-12
    assert values["log_survival"] <= optimum["max_log_survival"] + 1e-12
    return header, arrays


def test_cli_memoryless_em_writes_the_policy_its_values_and_how_it_was_found(memoryless_em_file):
    model, horizon, gamma = random_model(3, 4, 2, 3), 5, 0.9
    header, arrays = _check_best_memoryless(memoryless_em_file, model, horizon, gamma)
    method = header["policies"]["best_memoryless"]["method"]
    assert method.startswith("gradient EM, 2 iterations from uniform (a local optimum: a lower bound")
    assert "maxiter 100" in method
    em = gradient_em(model, horizon, 2, inner={"maxiter": 100}, progress=False)
    assert_allclose(arrays["best_memoryless_policy"], em.policy.table, rtol=0, atol=1e-12)
    read_ground_truth(memoryless_em_file)  # the library reader accepts it too


def test_cli_memoryless_policy_round_trips_a_stored_policy(tmp_path, memoryless_em_file):
    model, horizon, gamma = random_model(3, 4, 2, 3), 5, 0.9
    with np.load(memoryless_em_file, allow_pickle=False) as npz:
        stored = npz["best_memoryless_policy"]
    src = tmp_path / "policy.npy"
    np.save(src, stored)
    out = tmp_path / "supplied.npz"
    assert main([*MEMORYLESS_MODEL, "--memoryless-policy", str(src), "--out", str(out), "--quiet"]) == 0
    header, arrays = _check_best_memoryless(out, model, horizon, gamma)
    assert np.array_equal(arrays["best_memoryless_policy"], stored)
    assert header["policies"]["best_memoryless"]["method"] == f"supplied: {src}"
    first = read_ground_truth(memoryless_em_file)["header"]["policies"]["best_memoryless"]["values"]
    assert header["policies"]["best_memoryless"]["values"] == first
    # integer actions are stored as one-hot probabilities
    actions = tmp_path / "actions.npy"
    np.save(actions, np.array([1, 0, 1]))
    assert main([*MEMORYLESS_MODEL, "--memoryless-policy", str(actions), "--out", str(out), "--quiet"]) == 0
    _, arrays = _check_best_memoryless(out, model, horizon, gamma)
    assert np.array_equal(arrays["best_memoryless_policy"], np.eye(2)[[1, 0, 1]])


def test_cli_memoryless_em_on_a_fully_observed_model_searches_the_stationary_markov_policies(tmp_path):
    out = tmp_path / "mdp.npz"
    assert main(["--model", "random:4:3,2", "--horizon", "4", "--memoryless-em", "2",
                 "--memoryless-method", "gradient-em", "--memoryless-maxiter", "20",
                 "--out", str(out), "--quiet"]) == 0
    header, arrays = _check_best_memoryless(out, random_model(4, 3, 2), 4, DEFAULT_DISCOUNT)
    assert arrays["best_memoryless_policy"].shape == (3, 2)
    assert "maxiter 20" in header["policies"]["best_memoryless"]["method"]


def test_a_library_ground_truth_with_a_best_memoryless_policy_is_written(tmp_path):
    model = random_model(6, 5, 3, 2)
    best = best_deterministic_memoryless(model, 4).expected_log_reward_policy
    truth = with_best_memoryless(ground_truth(model, 4, 0.8), model, best, found_by="exhaustive")
    out = write_ground_truth(model, 4, tmp_path / "gt.npz", 0.8, truth=truth)
    header, arrays = _check_best_memoryless(out, model, 4, 0.8)
    assert header["policies"]["best_memoryless"]["method"] == "exhaustive"
    assert np.array_equal(arrays["best_memoryless_policy"], np.eye(3)[best.table])


@pytest.mark.parametrize("argv, message", [
    (["--memoryless-em", "2", "--memoryless-policy", "{d}/p.npy"], "not allowed with argument"),
    (["--memoryless-maxiter", "5"], "only applies with `--memoryless-em`"),
    (["--memoryless-em", "0"], "`--memoryless-em` 0: expected >= 1"),
    (["--memoryless-em", "2", "--memoryless-maxiter", "x"], "`--memoryless-maxiter` 'x'"),
    (["--memoryless-policy", "{d}/missing.npy"], "is not a readable .npy array"),
    (["--memoryless-policy", "{d}/bad.npy"], r"`--memoryless-policy` has shape (4, 2)"),
    (["--memoryless-policy", "{d}/rows.npy"], r"`--memoryless-policy[0]` sums to 0.5"),
    (["--memoryless-policy", "{d}/archive.npz"], "is an .npz archive"),
])
def test_cli_bad_memoryless_options_exit_2(tmp_path, capsys, argv, message):
    np.save(tmp_path / "p.npy", np.full((3, 2), 0.5))
    np.save(tmp_path / "bad.npy", np.full((4, 2), 0.5))
    np.save(tmp_path / "rows.npy", np.full((3, 2), 0.25))
    np.savez(tmp_path / "archive.npz", p=np.full((3, 2), 0.5))
    with pytest.raises(SystemExit) as exc:
        main([*MEMORYLESS_MODEL, "--out", str(tmp_path / "a.npz"), *[a.format(d=tmp_path) for a in argv]])
    assert exc.value.code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "a.npz").exists()


def test_cli_both_memoryless_options_exit_status_of_the_process(tmp_path):
    np.save(tmp_path / "p.npy", np.full((3, 2), 0.5))
    proc = subprocess.run([sys.executable, "-m", "survival_em.rl.groundtruth", *MEMORYLESS_MODEL,
                           "--memoryless-em", "2", "--memoryless-policy", str(tmp_path / "p.npy"),
                           "--out", str(tmp_path / "a.npz")], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "not allowed with argument" in proc.stderr
