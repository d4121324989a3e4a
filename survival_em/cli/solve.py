"""``survival-em solve FILE --horizon T``: the exact optimum of one model, in plain words.

For an MDP: max P(survive T) = exp(max_π log P(Ā_T | π)) by the survival DP, its policy (state →
action at t = 0, with how many states change action over t) and median lifetime; with
``--objective reward|both`` also max T·J_T by value iteration on r = log p, the survival of its
policy (the objective mismatch) and, for a model converted from rewards
(``metadata["reward_offset"]``), the value in the file's own units, value + T·offset. For a
POMDP: the exact history-dependent optima on the belief tree
(:func:`~survival_em.pomdp.belief_planning.belief_survival_dp`,
:func:`~survival_em.pomdp.belief_planning.belief_value_iteration`), the first action, and the
fully observed MDP's optimum as an upper bound. ``--json PATH`` (or ``-``) writes the same
numbers machine-readably. Exit status 0, or 2 on bad usage or bad input (one line on stderr):
a model that cannot be read, an output path that cannot be written, a run that would not fit in
memory, a POMDP horizon past the belief planner's reach.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from survival_em import __version__
from survival_em.core.atomic import write_atomic_file
from survival_em.core.errors import HorizonError
from survival_em.core.model import SurvivalModel
from survival_em.mdp.inference import evaluate
from survival_em.mdp.planning import survival_dp, value_iteration
from survival_em.pomdp.belief_planning import (
    belief_survival_dp,
    belief_value_iteration,
    evaluate_belief_policy,
)
from survival_em.pomdp.belief_space import BeliefSpaceTooLarge
from survival_em.worlds.catalog import add_model_file_arguments, model_file_options
from survival_em.worlds.cli_args import (
    MAX_MEMORY_HELP,
    MODEL_SPEC_HELP,
    check_run_memory,
    int_arg,
    load_checked,
    max_memory_arg,
    model_spec_arg,
    preflight,
)

__all__ = ["OneLineParser", "build_parser", "solve_model", "format_report", "main"]

#: Models with at most this many states get their whole t = 0 policy printed; larger ones
#: ``BIG_ROWS`` states (those with P(s₀) > 0 first) and a count.
SMALL_STATES = 20
BIG_ROWS = 10
#: The width the printed lines keep within.
WIDTH = 96
#: The longest state or action label printed (longer ones are cut, ending in '…').
LABEL_WIDTH = 20
MEDIAN_NOTE = "the smallest m with S(m+1) ≤ 1/2"


class OneLineParser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one line on stderr (exit 2), without the usage."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (--help for usage)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="survival-em solve",
        description="The exact optimum of a survival (PO)MDP over horizon T: max P(survive T), "
                    "its policy and median lifetime; max T·J_T with --objective reward|both.")
    parser.add_argument("model", type=model_spec_arg, metavar="FILE", help=MODEL_SPEC_HELP)
    parser.add_argument("--horizon", type=int_arg("--horizon"), required=True, metavar="T",
                        help="horizon T >= 1")
    parser.add_argument("--objective", choices=("survival", "reward", "both"), default="survival",
                        help="survival: max P(survive T) (default); reward: max T·J_T with "
                             "r = log p; both")
    parser.add_argument("--json", metavar="PATH",
                        help="also write every number as JSON (atomically); '-': JSON only, on "
                             "stdout")
    parser.add_argument("--quiet", action="store_true",
                        help="print only the optimum's line")
    parser.add_argument("--fully-observed", action="store_true",
                        help="plan on the hidden state (the MDP of a POMDP: an upper bound on "
                             "every observation-based policy); the paper grid is planned so by "
                             "default, its reachable beliefs being point masses (verify row Q6)")
    parser.add_argument("--max-memory", type=max_memory_arg, metavar="SIZE", help=MAX_MEMORY_HELP)
    parser.add_argument("--version", action="version", version=f"survival-em {__version__}")
    add_model_file_arguments(parser)
    return parser


# -- the numbers ---------------------------------------------------------------------------------


def _labels(labels) -> list[str] | None:
    return None if labels is None else [str(x) for x in labels]


def _hidden_state_mdp(model: SurvivalModel) -> SurvivalModel:
    """The model with its observations dropped (the fully observed upper bound)."""
    return model.fully_observed() if hasattr(model, "fully_observed") else model


def _model_json(model: SurvivalModel, spec: str) -> dict:
    meta = model.metadata
    return {"name": str(meta.get("name", "SurvivalModel")), "spec": spec,
            "n_states": model.n_states, "n_actions": model.n_actions,
            "n_observations": model.n_observations,
            "kind": "MDP" if model.is_fully_observed else "POMDP",
            "state_labels": _labels(model.state_labels),
            "action_labels": _labels(model.action_labels),
            "observation_labels": _labels(model.observation_labels),
            "metadata": meta}


def _probability(log_p: float) -> dict:
    return {"log_survival": float(log_p), "probability": math.exp(log_p)}


def _changing(table: np.ndarray) -> int:
    """How many states' action at some t differs from their action at t = 0."""
    return int(np.count_nonzero(np.any(table != table[0], axis=0)))


def _nats_lost(best: float, log_p: float) -> float:
    """log P of the optimum minus a policy's: 0 when both are −inf (death is sure either way)."""
    return 0.0 if best == log_p else float(best - log_p)


def _mdp_survival(model: SurvivalModel, horizon: int, dp) -> dict:
    table = np.asarray(dp.policy.table)
    ev = evaluate(model, dp.policy, horizon)
    return {"method": "survival DP (Markov, deterministic: optimal over all policies)",
            **_probability(dp.log_survival), "median_lifetime": ev.median_lifetime,
            "mean_lifetime": ev.mean_lifetime, "policy": table.tolist(),
            "states_changing_action": _changing(table)}


def _mdp_reward(model: SurvivalModel, horizon: int, dp) -> dict:
    vi = value_iteration(model, horizon=horizon)
    ev = evaluate(model, vi.policy, horizon)
    table = np.asarray(vi.policy.table)
    return {"method": "value iteration on r = log p", "expected_log_reward": float(vi.value),
            "policy": table.tolist(), "policy_log_survival": float(ev.log_survival),
            "policy_probability": math.exp(ev.log_survival),
            "policy_median_lifetime": ev.median_lifetime,
            "gap_nats": _nats_lost(dp.log_survival, ev.log_survival),
            "states_changing_action": _changing(table),
            "entries_differing_from_survival_policy": int(np.count_nonzero(
                table != np.asarray(dp.policy.table)))}


def _first_actions(space, policy_t0) -> list[dict]:
    return [{"observation": int(o), "probability": math.exp(float(lp)), "action": int(policy_t0[n])}
            for o, n, lp in zip(space.root_observation, space.root_node, space.root_log_prob,
                                strict=True)]


def _pomdp_survival(model: SurvivalModel, horizon: int) -> dict:
    bdp = belief_survival_dp(model, horizon)
    bound = survival_dp(_hidden_state_mdp(model), horizon)
    return {"method": "survival DP on the belief tree (optimal over history-dependent policies)",
            **_probability(bdp.log_survival),
            "belief_nodes": [int(len(v)) for v in bdp.node_log_survival],
            "first_action": _first_actions(bdp.space, bdp.policy[0]),
            "upper_bound": {"method": "survival DP on the fully observed MDP",
                            **_probability(bound.log_survival)}}


def _pomdp_reward(model: SurvivalModel, horizon: int, survival_log_p: float | None) -> dict:
    bvi = belief_value_iteration(model, horizon)
    ev = evaluate_belief_policy(model, bvi.space, bvi.policy)
    if survival_log_p is None:
        survival_log_p = belief_survival_dp(model, horizon).log_survival
    bound = value_iteration(_hidden_state_mdp(model), horizon=horizon)
    return {"method": "value iteration on the belief tree (optimal over history-dependent "
                      "policies)",
            "expected_log_reward": float(bvi.value),
            "belief_nodes": [int(len(v)) for v in bvi.node_values],
            "first_action": _first_actions(bvi.space, bvi.policy[0]),
            "policy_log_survival": float(ev.log_survival),
            "policy_probability": math.exp(ev.log_survival),
            "gap_nats": _nats_lost(survival_log_p, ev.log_survival),
            "upper_bound": {"method": "value iteration on the fully observed MDP",
                            "expected_log_reward": float(bound.value)}}


def _file_units(reward: dict, model: SurvivalModel, horizon: int) -> None:
    offset = model.metadata.get("reward_offset")
    if offset is not None:
        reward["reward_offset"] = float(offset)
        reward["file_value"] = reward["expected_log_reward"] + horizon * float(offset)


def solve_model(model: SurvivalModel, horizon: int, objective: str = "survival", *,
                spec: str = "") -> dict:
    """Every number ``survival-em solve`` prints, as a JSON-ready dict.

    Keys: ``model``, ``horizon``, ``objective``, and ``survival`` (objective survival or both)
    and ``reward`` (reward or both). Raises the belief planner's ``HorizonError`` or
    ``BeliefSpaceTooLarge`` on a POMDP whose belief tree is past its limits.
    """
    out = {"version": __version__, "model": _model_json(model, spec), "horizon": horizon,
           "objective": objective}
    if model.is_fully_observed:
        dp = survival_dp(model, horizon)
        if objective != "reward":
            out["survival"] = _mdp_survival(model, horizon, dp)
        if objective != "survival":
            out["reward"] = _mdp_reward(model, horizon, dp)
    else:
        if objective != "reward":
            out["survival"] = _pomdp_survival(model, horizon)
        if objective != "survival":
            known = out["survival"]["log_survival"] if "survival" in out else None
            out["reward"] = _pomdp_reward(model, horizon, known)
    if "reward" in out:
        _file_units(out["reward"], model, horizon)
    return out


# -- the words -----------------------------------------------------------------------------------


def _cut(text: str) -> str:
    return text if len(text) <= LABEL_WIDTH else text[:LABEL_WIDTH - 1] + "…"


def _name(labels: list[str] | None, i: int) -> str:
    return str(i) if labels is None else _cut(labels[i])


def _p(d: dict, key: str = "log_survival") -> str:
    log_p = d[key]
    return f"{math.exp(log_p):.6g} (log {log_p:.10g})"


def _wrap(entries: list[str], indent: str) -> list[str]:
    width = max(len(e) for e in entries) + 2
    per_line = max(1, (WIDTH - len(indent)) // width)
    return [indent + "".join(e.ljust(width) for e in entries[k:k + per_line]).rstrip()
            for k in range(0, len(entries), per_line)]


def _policy_lines(report: dict, table: list, initial: np.ndarray) -> list[str]:
    m = report["model"]
    n_s, states, actions = m["n_states"], m["state_labels"], m["action_labels"]
    if n_s <= SMALL_STATES:
        shown = list(range(n_s))
    else:  # the start states first, then the lowest indices
        order = np.concatenate([np.flatnonzero(initial > 0), np.flatnonzero(initial == 0)])
        shown = sorted(int(s) for s in order[:BIG_ROWS])
    row = table[0]
    lines = _wrap([f"{_name(states, s)} → {_name(actions, row[s])}" for s in shown], "            ")
    if len(shown) < n_s:
        lines.append(f"            … and {n_s - len(shown):,} more states (all in --json)")
    return lines


def _change_note(changing: int, n_s: int, horizon: int) -> str:
    if changing == 0 or horizon == 1:
        return "the same at every t < T"
    return f"time-varying: {changing:,} of {n_s:,} states change action over t < T"


def _median(median: int | None, horizon: int) -> str:
    return str(median) if median is not None else f"≥ {horizon} (S(T) > 1/2)"


def _first_action_line(first: list[dict], report: dict) -> str:
    m = report["model"]
    actions, observations = m["action_labels"], m["observation_labels"]
    if len(first) == 1:
        return f"first action: {_name(actions, first[0]['action'])}"
    pairs = ", ".join(f"{_name(observations, f['observation'])} → {_name(actions, f['action'])}"
                      for f in first[:6])
    more = f", … ({len(first)} first observations)" if len(first) > 6 else ""
    return f"first action by the first observation: {pairs}{more}"


def _survival_lines(report: dict, initial: np.ndarray) -> list[str]:
    s, t, m = report["survival"], report["horizon"], report["model"]
    lines = [f"survival    max P(survive {t}) = {_p(s)}"]
    if m["kind"] == "MDP":
        lines.append("            by the survival DP (optimal over all policies)")
        lines.append(f"lifetime    median {_median(s['median_lifetime'], t)} under this policy "
                     f"({MEDIAN_NOTE})")
        lines.append(f"policy      at t = 0, state → action "
                     f"({_change_note(s['states_changing_action'], m['n_states'], t)}):")
        lines += _policy_lines(report, s["policy"], initial)
    else:
        lines.append(f"            exact over history-dependent policies (belief tree of "
                     f"{sum(s['belief_nodes']):,} nodes)")
        lines.append(f"            {_first_action_line(s['first_action'], report)}")
        lines.append(f"bound       P(survive {t}) ≤ {_p(s['upper_bound'])}, the fully observed MDP")
    return lines


def _gap(nats: float) -> str:
    if nats == 0 or abs(nats) > 1e-12:
        return f"{nats:.6g} nats"
    return f"0 nats (to rounding: {nats:.1e})"


def _reward_lines(report: dict, initial: np.ndarray) -> list[str]:
    r, t, m = report["reward"], report["horizon"], report["model"]
    how = ("value iteration on r = log p" if m["kind"] == "MDP"
           else "belief value iteration, history-dependent")
    lines = [f"reward      max T·J_T = {r['expected_log_reward']:.10g} ({how})"]
    if "file_value" in r:
        lines.append(f"            in the file's units: {r['file_value']:.10g} = T·J_T + {t}·"
                     f"{r['reward_offset']:g} (the reward offset, max R)")
    lines += [f"            its policy's P(survive {t}) = {_p(r, 'policy_log_survival')}",
              f"mismatch    {_gap(r['gap_nats'])} of log P below the survival optimum"]
    if m["kind"] == "MDP":
        if "survival" not in report:
            lines.append(f"policy      at t = 0, state → action "
                         f"({_change_note(r['states_changing_action'], m['n_states'], t)}):")
            lines += _policy_lines(report, r["policy"], initial)
        else:
            lines.append(f"            its policy differs from the survival DP's at "
                         f"{r['entries_differing_from_survival_policy']:,} of "
                         f"{t * m['n_states']:,} (t, s)")
    else:
        lines.append(f"            {_first_action_line(r['first_action'], report)}")
        lines.append(f"bound       max T·J_T ≤ {r['upper_bound']['expected_log_reward']:.10g}, "
                     "the fully observed MDP")
    return lines


def format_report(report: dict, initial: np.ndarray, quiet: bool = False) -> list[str]:
    """The lines ``survival-em solve`` prints for a :func:`solve_model` report (each ≤ 100
    columns); ``initial``: the model's P(s₀), to list the start states of a large model first.
    ``quiet``: the optimum's line only."""
    m, t = report["model"], report["horizon"]
    body = []
    if "survival" in report:
        body += _survival_lines(report, initial)
    if "reward" in report:
        body += _reward_lines(report, initial)
    if quiet:
        return body[:1]
    sizes = f"S = {m['n_states']:,}, A = {m['n_actions']:,}"
    kind = ("an MDP" if m["kind"] == "MDP" else f"O = {m['n_observations']:,}, a POMDP")
    head = f"model       {_cut(m['name'])}: {sizes}, {kind}"
    spec, room = m["spec"], WIDTH - len(head) - 3
    if spec and spec != m["name"] and room > 8:
        head += f" [{spec if len(spec) <= room else '…' + spec[len(spec) - room + 1:]}]"
    note = [f"note        {m['note']}"] if m.get("note") else []
    return [head, *note, f"horizon     T = {t}", *body]


# -- the command line ----------------------------------------------------------------------------


def _spec_text(kind: str, opts: dict) -> str:
    if kind == "random":
        return f"random:{opts['seed']}:{','.join(map(str, opts['sizes']))}"
    return {"paper-grid": "paper-grid", "gym": opts.get("spec"), "file": opts.get("path")}[kind]


def _write_json(target: str, report: dict) -> None:
    def dump(fh):
        json.dump(report, fh, allow_nan=True)  # one line: the (T, S) policy tables are long
        fh.write("\n")

    if target == "-":
        dump(sys.stdout)
    else:
        write_atomic_file(Path(target), dump, mode="w")


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    kind, opts = args.model
    if args.json not in (None, "-"):
        preflight(parser, files=[("--json", args.json)], mkdir=True)
    model = load_checked(parser, kind, opts, args.max_memory, **model_file_options(args))
    check_run_memory(parser, model, args.horizon, args.max_memory,
                     f"`--horizon` {args.horizon} on {model!r}")
    note = None
    if not model.is_fully_observed and (args.fully_observed or kind == "paper-grid"):
        note = ("planned on the hidden state (--fully-observed)" if args.fully_observed else
                "planned on the state: the paper grid's reachable beliefs are point masses "
                "(verify row Q6), so its POMDP optimum is the MDP's")
        model = model.fully_observed()
    try:
        report = solve_model(model, args.horizon, args.objective, spec=_spec_text(kind, opts))
        if note is not None:
            report["model"]["note"] = note
    except (HorizonError, BeliefSpaceTooLarge) as exc:
        parser.error(f"`--horizon` {args.horizon} is past the exact belief planner's reach on "
                     f"{model!r}: {exc}; try a smaller `--horizon`, or --fully-observed for the "
                     "MDP bound")
    except MemoryError:
        parser.error(f"`--horizon` {args.horizon}: the run ran out of memory; try a smaller "
                     "`--horizon`")
    if args.json != "-":
        print("\n".join(format_report(report, model.initial, args.quiet)))
    if args.json is not None:
        try:
            _write_json(args.json, report)
        except OSError as exc:
            print(f"{parser.prog}: error: `--json` {args.json!r}: {type(exc).__name__}: {exc}",
                  file=sys.stderr)
            return 2
    return 0
