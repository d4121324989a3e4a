"""POMDP policy-graph files: the history-dependent optimum an observation-based agent should reach.

``python -m survival_em.rl.groundtruth --pomdp ... --out FILE`` writes, next to ``FILE``,
``FILE.pomdp.npz`` (:func:`pomdp_graph_path`): for both objectives (max T·J_T and
max log P(Ā_T) over policies that see only observations) the policy graph of
:func:`survival_em.pomdp.optimum.pomdp_optimum` and its bracket ``lower ≤ optimum ≤ upper``
(equal when ``exact``). An RL engineer runs a graph with
:class:`~survival_em.pomdp.policy_graph.GraphAgent` in :class:`~survival_em.rl.env.SurvivalEnv`;
``values`` are its exact T·J_T and log P(Ā_T), the numbers an agent's Monte Carlo estimate
should reach.

Layout (format ``survival-em-policy-graph``, version 1), a ``numpy.savez_compressed`` archive,
``numpy.load(FILE, allow_pickle=False)``; with OBJ ∈ {expected_log_reward, log_survival},
K_t the nodes of depth t and O the observations:

=========================  =================  =================================================
key                        shape, dtype       content
=========================  =================  =================================================
``header``                 (n,) uint8         UTF-8 JSON: format, version, horizon, the model's
                                              sizes and hash (as the ground-truth file), and per
                                              objective lower, upper, exact, method, values
``OBJ_root_observation``   (R,) i8            the first observations o₀ with P(o₀) > 0
``OBJ_root_node``          (R,) i8            the node of depth 0 entered on each
``OBJ_node_offsets``       (T + 1,) i8        depth t's nodes are ``offsets[t] .. offsets[t+1]−1``
``OBJ_actions``            (Σ K_t,) i8        each node's action
``OBJ_successors``         (Σ_{t<T−1} K_t, O) the node (numbered within its depth t + 1) entered
                           i8                 on o', −1 where o' cannot follow
=========================  =================  =================================================

:func:`read_policy_graphs` checks the format, version and every index against the header's
sizes (:func:`~survival_em.pomdp.policy_graph.check_plan`) before returning the plans.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from survival_em.core.atomic import write_atomic_file
from survival_em.core.errors import ModelFileError, PolicyError
from survival_em.core.model import SurvivalModel
from survival_em.formats.npz import read_npz_with_header
from survival_em.pomdp.optimum import PomdpOptimum
from survival_em.pomdp.policy_graph import LayeredPlan, check_plan
from survival_em.rl.groundtruth_file import model_hash

__all__ = ["FORMAT", "FORMAT_VERSION", "PolicyGraphFileError", "pomdp_graph_path",
           "write_policy_graphs", "read_policy_graphs"]

FORMAT = "survival-em-policy-graph"
FORMAT_VERSION = 1
OBJECTIVES = ("expected_log_reward", "log_survival")


class PolicyGraphFileError(ModelFileError):
    """A policy-graph file is missing, corrupt, of another format, or does not fit its header."""


def pomdp_graph_path(path: str | os.PathLike) -> Path:
    """``FILE.pomdp.npz`` for the ground-truth ``FILE``."""
    path = Path(path)
    return path.with_name(path.name + ".pomdp.npz")


def _flat(plan: LayeredPlan) -> dict:
    sizes = [len(a) for a in plan.actions]
    n_o = plan.successors[0].shape[1] if plan.successors else 0
    return {"root_observation": plan.root_observation, "root_node": plan.root_node,
            "node_offsets": np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64),
            "actions": np.concatenate(plan.actions).astype(np.int64),
            "successors": (np.concatenate(plan.successors) if plan.successors
                           else np.zeros((0, n_o))).astype(np.int64)}


def write_policy_graphs(model: SurvivalModel, horizon: int, optima: dict, path: str | os.PathLike,
                        *, source: str | None = None) -> Path:
    """Write ``optima`` (objective → :class:`~survival_em.pomdp.optimum.PomdpOptimum`) atomically."""
    path = Path(path)
    arrays, entries = {}, {}
    for obj in OBJECTIVES:
        opt: PomdpOptimum = optima[obj]
        for key, value in _flat(opt.policy).items():
            arrays[f"{obj}_{key}"] = np.ascontiguousarray(value)
        entries[obj] = {"lower": float(opt.lower), "upper": float(opt.upper), "exact": bool(opt.exact),
                        "method": opt.method, "values": dict(opt.values._asdict()),
                        "nodes": int(sum(opt.policy.n_nodes))}
    header = {"format": FORMAT, "version": FORMAT_VERSION, "horizon": int(horizon), "source": source,
              "model": {"n_states": model.n_states, "n_actions": model.n_actions,
                        "n_observations": model.n_observations, "hash": model_hash(model)},
              "objectives": entries}
    arrays["header"] = np.frombuffer(json.dumps(header, sort_keys=True, allow_nan=True).encode(),
                                     dtype=np.uint8)
    write_atomic_file(path, lambda fh: np.savez_compressed(fh, **arrays), mkdir=False)
    return path


def _plan_from(arrays: dict, obj: str, horizon: int, n_o: int, n_a: int, p: str) -> LayeredPlan:
    try:
        off = arrays[f"{obj}_node_offsets"]
        acts, succ = arrays[f"{obj}_actions"], arrays[f"{obj}_successors"]
        roots = arrays[f"{obj}_root_observation"], arrays[f"{obj}_root_node"]
    except KeyError as exc:
        raise PolicyGraphFileError(f"`path` {p} lacks the array `{exc.args[0]}`") from None
    if off.shape != (horizon + 1,) or off[0] != 0 or np.any(np.diff(off) < 1) or off[-1] != len(acts):
        raise PolicyGraphFileError(f"`path` {p}: `{obj}_node_offsets` {off.tolist()[:8]}… does not "
                                   f"split {len(acts)} nodes into {horizon} depths")
    if succ.ndim != 2 or succ.shape[0] != off[-2]:
        raise PolicyGraphFileError(f"`path` {p}: `{obj}_successors` has shape {succ.shape}: expected "
                                   f"({int(off[-2])}, {n_o})")
    plan = LayeredPlan(roots[0], roots[1], tuple(acts[off[t]:off[t + 1]] for t in range(horizon)),
                       tuple(succ[off[t]:off[t + 1]] for t in range(horizon - 1)))
    try:
        return check_plan(plan, n_o, n_a)
    except PolicyError as exc:
        raise PolicyGraphFileError(f"`path` {p}, {obj}: {exc}") from None


def read_policy_graphs(path: str | os.PathLike) -> dict:
    """``{"header": dict, "plans": {objective: LayeredPlan}}`` of a :func:`write_policy_graphs` file."""
    p = repr(str(path))
    header, arrays = read_npz_with_header(Path(path), error=PolicyGraphFileError, fmt=FORMAT,
                                          version=FORMAT_VERSION, what="policy-graph file")
    try:
        horizon = header["horizon"]
        n_o, n_a = header["model"]["n_observations"], header["model"]["n_actions"]
    except (KeyError, TypeError) as exc:
        raise PolicyGraphFileError(f"`path` {p}: the header lacks {exc}") from None
    for name, value in (("horizon", horizon), ("model.n_observations", n_o), ("model.n_actions", n_a)):
        if type(value) is not int or value < 1:
            raise PolicyGraphFileError(f"`path` {p}: header `{name}` is {value!r}: expected an integer >= 1")
    return {"header": header,
            "plans": {obj: _plan_from(arrays, obj, horizon, n_o, n_a, p) for obj in OBJECTIVES}}
