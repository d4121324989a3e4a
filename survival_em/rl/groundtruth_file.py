"""Ground-truth files: the optimal policies of a model, their exact values and survival curves.

    python -m survival_em.rl.groundtruth --model paper-grid|PATH.npz|random:SEED[:S,A[,O]]
                                      --horizon T [--discount 0.95] --out FILE [--quiet]
                                      [--memoryless-em K [--memoryless-method mirror]
                                         [--memoryless-gtol 1e-6] [--memoryless-maxiter 100]
                                       | --memoryless-policy POLICY.npy]

writes ``FILE`` and ``FILE.json`` (the name ``FILE`` exactly as given, ``.json``
appended), each atomically (a temporary file in the same folder, renamed).  Exit
status 0 on success, 2 on bad usage (a bad option, a model that cannot be
loaded, a missing output folder, a memoryless policy file that does not fit the
model, both memoryless options at once).  The library API is
:func:`write_ground_truth` and :func:`read_ground_truth`.

The best memoryless policy (optional)
-------------------------------------
There is no exact optimiser over memoryless observation policies π(a|o) for a
large POMDP (A^O deterministic policies, and the optimum may be stochastic), so
the file can hold the best one *found*, with how it was found:

* ``--memoryless-em K`` runs at most K iterations of ``--memoryless-method`` from the
  uniform policy.  The default, ``mirror``, and ``squarem``, ``em``, ``lbfgs`` climb
  log P(Ā_T) over stationary memoryless policies
  (:func:`survival_em.pomdp.memoryless_opt.optimise_memoryless`) and stop once the KKT
  residual — the Frank–Wolfe gap Σ_o [max_a ∂log P/∂π(a|o) − Σ_a π(a|o) ∂log P/∂π(a|o)],
  0 exactly at a KKT point (proofs/memoryless_kkt.md) — is ≤ ``--memoryless-gtol``
  (default 1e-6).  ``policies.best_memoryless.certificate`` records the objective, the
  method, the value, the residual, gtol, ``converged``, ``monotone``, the iterations and
  evaluations; a KKT point is a local optimum: its values are lower bounds on the best
  memoryless ones.  ``gradient-em`` runs parametric Algorithm 1 instead,
  :func:`survival_em.pomdp.gradient_em.gradient_em` with ``policy_class="memoryless"``,
  each inner L-BFGS-B ascent capped at ``--memoryless-maxiter`` iterations (default 100):
  it climbs T·J_T and records no certificate.  On a fully observed model o = s, so these
  search the stationary Markov policies (whose best value can still be below the
  time-varying optima).
* ``--memoryless-policy POLICY.npy`` stores a policy computed elsewhere (e.g. a
  long offline run): an (O, A) float array of probabilities (rows sum to 1 within
  1e-12) or an (O,) integer array of actions, read with ``allow_pickle=False``.

Either way the policy is evaluated exactly, like the others.

File layout (format ``survival-em-ground-truth``, version 1)
-------------------------------------------------------------
``FILE`` is a NumPy ``.npz`` archive (``numpy.savez_compressed``; read it with
``numpy.load(FILE, allow_pickle=False)``); no array has an object dtype.  With
T the horizon and S the number of states:

=================================  ============  ==========================================
key                                shape, dtype  content
=================================  ============  ==========================================
``header``                         (n,) uint8    the UTF-8 bytes of the JSON header below
``vi_finite_policy``               (T, S) int8   finite-horizon value iteration: the action
                                                 a = d_t(s) at time t (max T·J_T)
``vi_finite_state_values``         (S,) f8       V₀(s) = max E[Σ_{t<T} log p | s₀ = s]
``vi_discounted_policy``           (S,) int8     discounted value iteration (γ), stationary
``vi_discounted_state_values``     (S,) f8       V*(s), the discounted optimum per state
``survival_dp_policy``             (T, S) int8   the survival DP (max log P(Ā_T))
``survival_dp_state_log_survival`` (S,) f8       max log P(A₁..A_T = 1 | s₀ = s)
``best_memoryless_policy``         (O, A) f8     only with a memoryless option: π(a | o),
                                                 the best memoryless policy found
                                                 (one-hot rows for a deterministic one)
``<name>_survival_curve``          (T+1,) f8     S(t) = P(A₁ = … = A_t = 1), t = 0 .. T, for
                                                 <name> in vi_finite, vi_discounted,
                                                 survival_dp, uniform (and best_memoryless)
``<name>_log_survival_curve``      (T+1,) f8     log S(t) (finite where S(t) underflows)
=================================  ============  ==========================================

The policies are int8 whenever A ≤ 127 (int32 otherwise; the header gives every
array's dtype and shape).  Actions index the model's actions (the paper grid:
0 UP, 1 DOWN, 2 RIGHT, 3 LEFT, 4 EAT); states index the model's states (the
paper grid's encoding is in :mod:`survival_em.worlds.grid` and in the header's
``model.metadata``).  The uniform policy, π(a|s) = 1/A, is not stored.  The
``best_memoryless_*`` arrays are absent, and ``policies.best_memoryless`` in the
header is null, unless a memoryless option was given; the policy acts through
P(o | s): π(a | s) = Σ_o P(o | s) π(a | o) (o = s for a fully observed model).

``FILE.json`` is the same header as a JSON file, plus ``"npz": {"file", "bytes",
"sha256"}``, the name, size and SHA-256 of ``FILE`` (of the whole archive: every
array, ``best_memoryless_*`` included), so that a pair left inconsistent by an
interrupted rewrite is detected (``FILE`` is replaced first).

The header (a JSON object; numbers are IEEE doubles written with Python's
shortest round-trip ``repr``, so they read back bit for bit; -Infinity may
appear for a log-probability that is -inf; null for an absent value):

* ``format``, ``version``, ``created`` (UTC, ISO 8601), ``library``
  (``{"name": "survival-em", "version": ...}``), ``horizon`` (T), ``discount`` (γ);
* ``model``: ``source`` (the ``--model`` argument, or null), ``n_states``,
  ``n_actions``, ``n_observations``, ``fully_observed``, ``survival_shape``,
  ``metadata`` (every parameter of the model: ``model.metadata``), and ``hash``
  (``algorithm``, ``value``, ``description``: how :func:`model_hash` is computed);
* ``conventions``: the definitions of every value, in words;
* ``optimum``: ``max_expected_log_reward`` (max T·J_T), ``max_log_survival`` (max
  log P(Ā_T)), ``max_discounted_value`` and ``max_discounted_error_bound``;
* ``policies``: for each of ``vi_finite``, ``vi_discounted``, ``survival_dp``,
  ``uniform`` and ``best_memoryless`` (null when absent), a ``description``, the
  ``arrays`` that hold it, and its exact ``values``: ``expected_log_reward`` (T·J_T),
  ``log_survival`` (log P(Ā_T) = log S(T)), ``survival_probability`` (S(T)),
  ``median_lifetime`` (smallest m with S(m+1) ≤ 1/2, null if S(T) > 1/2),
  ``mean_lifetime`` (Σ_{t=1}^{T} S(t)), ``discounted_value`` (E Σ γᵗ log p on the
  process without death), ``discounted_horizon`` (null: the infinite sum, for a
  stationary policy; T: the sum over t < T, for a time-varying one) and
  ``discounted_error_bound``; ``best_memoryless`` also has a ``method``: how it was
  found ("mirror on log P(Ā_T) ..., KKT residual ..., a lower bound on the best
  memoryless value, not the optimum", "gradient EM, K iterations from uniform, ..." or
  "supplied: POLICY.npy"), and, from the log P methods, a ``certificate`` (above);
* ``arrays``: for every key of ``FILE`` but ``header``, its ``shape``, ``dtype``
  (NumPy's ``dtype.str``, e.g. ``"|i1"``, ``"<f8"``) and ``description``.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import math
import os
from pathlib import Path

import numpy as np

from survival_em import __version__
from survival_em.core.atomic import write_atomic_file
from survival_em.core.checks import check_discount
from survival_em.core.errors import HorizonError, ModelError, ModelFileError
from survival_em.core.model import SurvivalModel
from survival_em.formats.npz import read_npz_with_header
from survival_em.mdp.discounted import DEFAULT_DISCOUNT
from survival_em.rl.reference import (
    GroundTruth,
    Reference,
    ground_truth,
)

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "GroundTruthFileError",
    "HASH_DESCRIPTION",
    "model_hash",
    "read_ground_truth",
    "write_ground_truth",
]


FORMAT = "survival-em-ground-truth"
FORMAT_VERSION = 1

HASH_DESCRIPTION = (
    "SHA-256 over, in this order, the arrays transition_matrix.data, transition_matrix.indices, "
    "transition_matrix.indptr, survival, initial and, when the model has observations, "
    "observations.data, observations.indices, observations.indptr (the CSR arrays as the model "
    "holds them: canonical, sorted indices, no explicit zeros; in a survival-em model file they "
    "are tm_data, tm_indices, tm_indptr, survival, initial, obs_data, obs_indices, obs_indptr). "
    "Each array is cast to little-endian float64 ('<f8', data, survival, initial) or int64 "
    "('<i8', indices, indptr) and fed as the ASCII line '<name> <dtype> <d0>,<d1>,...\\n' "
    "(name as above, shape dimensions in decimal) followed by its C-order bytes. A fully "
    "observed model feeds the line 'observations none\\n' instead of the three observation arrays."
)

_POLICIES = {
    "vi_finite": "finite-horizon value iteration on r = log p: maximises T·J_T; deterministic, "
                 "time-varying (T, S), ties to the lowest action",
    "vi_discounted": "discounted value iteration on r = log p (γ = discount, sup-norm error "
                     "<= max_discounted_error_bound): deterministic, stationary (S,), greedy",
    "survival_dp": "the survival dynamic program: maximises log P(Ā_T) = log S(T); "
                   "deterministic, time-varying (T, S), ties to the lowest action",
    "uniform": "the uniformly random policy π(a|s) = 1/A (not stored)",
    "best_memoryless": "the best memoryless observation policy found (see method): stationary "
                       "π(a|o), (O, A), acting through P(o|s); not a proven optimum: its values "
                       "are lower bounds on the best memoryless values",
}

_CONVENTIONS = {
    "draws": "A_{t+1} depends on s_t (and a_t), t = 0 .. T-1; A_0 = 1",
    "survival_curve": "S(t) = P(A_1 = ... = A_t = 1), t = 0 .. T, S(0) = 1; the lifetime L has "
                      "P(L >= t) = S(t)",
    "log_survival": "log P(Ā_T) = log S(T)",
    "expected_log_reward": "T·J_T = E[sum_{t=0}^{T-1} log p(s_t, a_t)] on the process without death",
    "discounted_value": "E[sum_t γ^t log p(s_t, a_t)] from s_0 ~ initial, on the process without "
                        "death: t = 0 .. ∞ when discounted_horizon is null, t = 0 .. T-1 otherwise",
    "median_lifetime": "the smallest m with S(m+1) <= 1/2 (null when S(T) > 1/2)",
    "mean_lifetime": "E[min(L, T)] = sum_{t=1}^{T} S(t)",
    "policy_arrays": "policy[t, s] (time-varying) or policy[s] (stationary): the action index; "
                     "best_memoryless_policy[o, a] = π(a | o), probabilities",
}


class GroundTruthFileError(ModelFileError):
    """A ground-truth file is missing, truncated, corrupt, inconsistent or of another format."""


# -- the model hash ------------------------------------------------------------------------------
def model_hash(model: SurvivalModel) -> str:
    """The SHA-256 (hex) of the model's arrays, as :data:`HASH_DESCRIPTION` states.

    Reproducible with numpy and hashlib alone from a model file of
    :func:`survival_em.formats.npz.save_model` (its ``tm_*``, ``survival``, ``initial`` and
    ``obs_*`` arrays).
    """
    digest = hashlib.sha256()

    def feed(name: str, array: np.ndarray, dtype: str) -> None:
        a = np.ascontiguousarray(np.asarray(array).astype(dtype, copy=False))
        shape = ",".join(str(int(d)) for d in a.shape)
        digest.update(f"{name} {dtype} {shape}\n".encode("ascii"))
        digest.update(a.tobytes(order="C"))

    tm = model.transition_matrix
    feed("transition_matrix.data", tm.data, "<f8")
    feed("transition_matrix.indices", tm.indices, "<i8")
    feed("transition_matrix.indptr", tm.indptr, "<i8")
    feed("survival", model.survival, "<f8")
    feed("initial", model.initial, "<f8")
    obs = model.observations
    if obs is None:
        digest.update(b"observations none\n")
    else:
        feed("observations.data", obs.data, "<f8")
        feed("observations.indices", obs.indices, "<i8")
        feed("observations.indptr", obs.indptr, "<i8")
    return digest.hexdigest()


# -- writing -------------------------------------------------------------------------------------
def _values(ref: Reference) -> dict:
    return {
        "expected_log_reward": float(ref.expected_log_reward),
        "log_survival": float(ref.log_survival),
        "survival_probability": float(math.exp(ref.log_survival)),
        "median_lifetime": ref.median_lifetime,
        "mean_lifetime": float(ref.mean_lifetime),
        "discounted_value": float(ref.discounted_value),
        "discounted_horizon": ref.discounted_horizon,
        "discounted_error_bound": float(ref.discounted_error_bound),
    }


def _arrays(gt: GroundTruth) -> tuple[dict, dict]:
    """The npz arrays and their header descriptions."""
    arrays, described = {}, {}

    def put(key: str, value: np.ndarray, description: str) -> None:
        arrays[key] = np.ascontiguousarray(value)
        described[key] = {"shape": list(arrays[key].shape), "dtype": arrays[key].dtype.str,
                          "description": description}

    put("vi_finite_policy", gt.value_iteration.policy.table,
        "action a = d_t(s) of finite-horizon value iteration, [t, s]")
    put("vi_finite_state_values", gt.state_values, "V_0(s) = max E[sum_{t<T} log p | s_0 = s]")
    put("vi_discounted_policy", gt.discounted_value_iteration.policy.table,
        "action a = d(s) of discounted value iteration, [s]")
    put("vi_discounted_state_values", gt.discounted_state_values,
        "V*(s), the optimal discounted value per state")
    put("survival_dp_policy", gt.survival_dp.policy.table,
        "action a = d_t(s) of the survival DP, [t, s]")
    put("survival_dp_state_log_survival", gt.state_log_survival, "max log P(A_1..A_T = 1 | s_0 = s)")
    if gt.best_memoryless is not None:
        put("best_memoryless_policy", _probabilities(gt.best_memoryless.policy),
            "pi(a | o) of the best memoryless policy found, [o, a] (see policies.best_memoryless)")
    for name, ref in _references(gt).items():
        put(f"{name}_survival_curve", ref.survival_curve, f"S(t), t = 0 .. T, of {name}")
        put(f"{name}_log_survival_curve", ref.log_survival_curve, f"log S(t), t = 0 .. T, of {name}")
    return arrays, described


def _references(gt: GroundTruth) -> dict[str, Reference]:
    refs = {"vi_finite": gt.value_iteration, "vi_discounted": gt.discounted_value_iteration,
            "survival_dp": gt.survival_dp, "uniform": gt.uniform}
    if gt.best_memoryless is not None:
        refs["best_memoryless"] = gt.best_memoryless
    return refs


def _probabilities(policy) -> np.ndarray:
    """π(a | o) as an (O, A) float64 array (one-hot rows for integer actions)."""
    table = policy.table
    if policy.deterministic:
        return np.eye(policy.n_actions)[table]
    return np.asarray(table, dtype=np.float64)


def _header(model: SurvivalModel, gt: GroundTruth, described: dict, source: str | None) -> dict:
    policies = {"best_memoryless": None}
    for name, ref in _references(gt).items():
        keys = [k for k in described if k.startswith(name + "_")]
        policies[name] = {"description": _POLICIES[name], "arrays": keys, "values": _values(ref)}
    if gt.best_memoryless is not None:
        policies["best_memoryless"]["method"] = gt.best_memoryless_method
        if gt.best_memoryless_certificate is not None:
            policies["best_memoryless"]["certificate"] = gt.best_memoryless_certificate
    return {
        "format": FORMAT,
        "version": FORMAT_VERSION,
        "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "library": {"name": "survival-em", "version": __version__},
        "horizon": gt.horizon,
        "discount": gt.discount,
        "model": {
            "source": source,
            "n_states": model.n_states,
            "n_actions": model.n_actions,
            "n_observations": model.n_observations,
            "fully_observed": model.is_fully_observed,
            "survival_shape": list(model.survival.shape),
            "metadata": model.metadata,
            "hash": {"algorithm": "sha256", "value": model_hash(model),
                     "description": HASH_DESCRIPTION},
        },
        "conventions": _CONVENTIONS,
        "optimum": {
            "max_expected_log_reward": float(gt.max_expected_log_reward),
            "max_log_survival": float(gt.max_log_survival),
            "max_discounted_value": float(gt.max_discounted_value),
            "max_discounted_error_bound": float(gt.max_discounted_error_bound),
        },
        "policies": policies,
        "arrays": described,
    }


def _atomic_write(path: Path, write) -> None:
    write_atomic_file(path, write, mkdir=False)


def _sha256_file(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def sidecar_path(path: str | os.PathLike) -> Path:
    """``FILE.json`` for ``FILE``."""
    path = Path(path)
    return path.with_name(path.name + ".json")


def write_ground_truth(model: SurvivalModel, horizon: int, path: str | os.PathLike,
                       discount: float = DEFAULT_DISCOUNT, *, source: str | None = None,
                       truth: GroundTruth | None = None) -> Path:
    """Compute the ground truth of ``model`` and write ``path`` and ``path.json`` atomically.

    Parameters
    ----------
    model : SurvivalModel
    horizon : int
        T ≥ 1.
    path : path
        The ``.npz`` to write (its name is used as given); ``path.json`` is written next to it.
    discount : float
        γ ∈ (0, 1) (default 0.95).
    source : str, optional
        How the model was specified (recorded in the header).
    truth : GroundTruth, optional
        A ground truth already computed by :func:`survival_em.rl.reference.ground_truth` for this
        model, ``horizon`` and ``discount``.  Its ``best_memoryless`` (set by
        :func:`survival_em.rl.reference.with_best_memoryless`), when present, is written as the
        ``best_memoryless_*`` arrays and ``policies.best_memoryless`` with its ``method``;
        a ground truth computed here has none.

    Returns
    -------
    Path
        ``path``.  The layout is the module docstring's.
    """
    path = Path(path)
    gamma = check_discount(discount, HorizonError)
    if truth is None:
        truth = ground_truth(model, horizon, gamma)
    elif (truth.horizon != horizon or truth.discount != gamma
          or (truth.n_states, truth.n_actions, truth.n_observations)
          != (model.n_states, model.n_actions, model.n_observations)):
        raise ModelError("`truth` is for another horizon, discount or model")
    arrays, described = _arrays(truth)
    header = _header(model, truth, described, source)
    header_bytes = json.dumps(header, sort_keys=True, allow_nan=True).encode("utf-8")
    arrays["header"] = np.frombuffer(header_bytes, dtype=np.uint8)
    _atomic_write(path, lambda fh: np.savez_compressed(fh, **arrays))
    sidecar = dict(header, npz={"file": path.name, "bytes": path.stat().st_size,
                                "sha256": _sha256_file(path)})
    text = json.dumps(sidecar, sort_keys=True, indent=1, allow_nan=True) + "\n"
    _atomic_write(sidecar_path(path), lambda fh: fh.write(text.encode("utf-8")))
    return path


# -- reading -------------------------------------------------------------------------------------
def read_ground_truth(path: str | os.PathLike) -> dict:
    """Read a file of :func:`write_ground_truth`: ``{"header": dict, "arrays": {key: ndarray}}``.

    Checks the format and version, that every array the header lists is present
    with its shape and dtype, and, when ``path.json`` exists, that it describes
    this very file (its ``npz.sha256``).

    Raises
    ------
    GroundTruthFileError
        The file is missing, truncated, corrupt, of another format or version, or
        inconsistent with its header or its ``.json``.
    """
    path = Path(path)
    header, arrays = read_npz_with_header(path, error=GroundTruthFileError, fmt=FORMAT,
                                          version=FORMAT_VERSION, what="ground-truth file")
    for key, spec in header.get("arrays", {}).items():
        if key not in arrays:
            raise GroundTruthFileError(f"`path` {str(path)!r} lacks the array `{key}`")
        a = arrays[key]
        if list(a.shape) != spec["shape"] or a.dtype.str != spec["dtype"]:
            raise GroundTruthFileError(
                f"`path` {str(path)!r}: `{key}` is {a.dtype.str} {list(a.shape)}, the header says "
                f"{spec['dtype']} {spec['shape']}")
    side = sidecar_path(path)
    if side.exists():
        try:
            recorded = json.loads(side.read_text(encoding="utf-8"))["npz"]["sha256"]
        except (OSError, UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError) as exc:
            raise GroundTruthFileError(f"`{side}` is not a readable ground-truth sidecar: {exc}") from exc
        if recorded != _sha256_file(path):
            raise GroundTruthFileError(
                f"`{side}` records the SHA-256 of another file than `{path}` (an interrupted rewrite?)")
    return {"header": header, "arrays": arrays}


