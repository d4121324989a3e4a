"""``python -m survival_em.rl.groundtruth --memoryless-em K --memoryless-method M``: the log P
optimisers of survival_em/pomdp/memoryless_opt.py in the ground-truth file, with the value and
the KKT residual recorded honestly, and bad values exiting 2."""

from __future__ import annotations

import json

import numpy as np
import pytest
from numpy.testing import assert_allclose

from survival_em.core.policy import observation_policy
from survival_em.mdp.inference import evaluate
from survival_em.pomdp.memoryless_grad import memoryless_log_survival
from survival_em.pomdp.memoryless_opt import kkt_residual, optimise_memoryless
from survival_em.rl.groundtruth import DEFAULT_MEMORYLESS_METHOD, main
from survival_em.worlds.random_models import random_model

MODEL = ["--model", "random:3:4,2,3", "--horizon", "5", "--discount", "0.9"]


def _model():
    return random_model(3, 4, 2, 3), 5


@pytest.mark.parametrize("method", ["squarem", "em", "mirror", "lbfgs"])
def test_the_file_records_the_method_the_value_and_the_kkt_residual(tmp_path, method):
    out = tmp_path / "gt.npz"
    assert main([*MODEL, "--memoryless-em", "500", "--memoryless-method", method,
                 "--memoryless-gtol", "1e-9", "--out", str(out), "--quiet"]) == 0
    header = json.loads((tmp_path / "gt.npz.json").read_text())
    entry = header["policies"]["best_memoryless"]
    cert = entry["certificate"]
    model, horizon = _model()
    with np.load(out, allow_pickle=False) as npz:
        probs = npz["best_memoryless_policy"]
    # the residual and the value are those of the stored policy, recomputed here
    ev = memoryless_log_survival(model, probs, horizon)
    assert_allclose(cert["kkt_residual"], kkt_residual(ev), rtol=1e-9, atol=1e-15)
    assert_allclose(cert["value"], evaluate(model, observation_policy(model, probs), horizon).log_survival,
                    rtol=0, atol=1e-12)
    assert cert["value"] == entry["values"]["log_survival"] or abs(
        cert["value"] - entry["values"]["log_survival"]) <= 1e-12
    assert cert["method"] == method and cert["objective"] == "log_survival"
    assert cert["converged"] is (cert["kkt_residual"] <= 1e-9)
    # the optimum of this model is a vertex, which plain EM approaches only sublinearly
    assert cert["converged"] is (method != "em")
    assert ("NOT a KKT point" in entry["method"]) is (method == "em")
    assert cert["gtol"] == 1e-9 and cert["local_optimum_only"] is True
    assert entry["method"].startswith(f"{method} on log P") and "lower bound" in entry["method"]
    assert "not the optimum" in entry["method"]
    direct = optimise_memoryless(model, horizon, method, max_iter=500, gtol=1e-9)
    assert_allclose(probs, direct.probs, rtol=0, atol=1e-12)


def test_the_default_method_and_a_run_that_does_not_converge_says_so(tmp_path):
    out = tmp_path / "gt.npz"
    assert main([*MODEL, "--memoryless-em", "1", "--memoryless-gtol", "0", "--out", str(out),
                 "--quiet"]) == 0
    entry = json.loads((tmp_path / "gt.npz.json").read_text())["policies"]["best_memoryless"]
    assert entry["certificate"]["method"] == DEFAULT_MEMORYLESS_METHOD
    assert entry["certificate"]["converged"] is False and entry["certificate"]["kkt_residual"] > 0
    assert "NOT a KKT point" in entry["method"]


@pytest.mark.parametrize("argv, message", [
    (["--memoryless-em", "2", "--memoryless-method", "newton"], "invalid choice: 'newton'"),
    (["--memoryless-em", "2", "--memoryless-gtol", "-1"], "`--memoryless-gtol` -1.0"),
    (["--memoryless-em", "2", "--memoryless-gtol", "nan"], "`--memoryless-gtol` nan"),
    (["--memoryless-em", "2", "--memoryless-gtol", "x"], "`--memoryless-gtol` 'x'"),
    (["--memoryless-gtol", "1e-6"], "`--memoryless-gtol` only applies with `--memoryless-em`"),
    (["--memoryless-method", "em"], "`--memoryless-method` only applies with `--memoryless-em`"),
    (["--memoryless-em", "2", "--memoryless-maxiter", "5"],
     "`--memoryless-maxiter` only applies with `--memoryless-method gradient-em`"),
    (["--memoryless-em", "2", "--memoryless-method", "gradient-em", "--memoryless-gtol", "1e-6"],
     "does not apply to `--memoryless-method gradient-em`"),
])
def test_bad_memoryless_options_exit_2(tmp_path, capsys, argv, message):
    with pytest.raises(SystemExit) as exc:
        main([*MODEL, *argv, "--out", str(tmp_path / "gt.npz"), "--quiet"])
    assert exc.value.code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "gt.npz").exists()
