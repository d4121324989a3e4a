"""The package layout is the architecture: layers import one way, and the public API is whole."""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

import survival_em

PKG = Path(survival_em.__file__).resolve().parent

#: Each layer may import from the layers listed for it (and from itself).
ALLOWED = {
    "core": set(),
    "formats": {"core", "mdp"},  # the reward conversion of claim C12 (mdp.reward_mdp)
    "mdp": {"core"},
    "pomdp": {"core", "mdp"},
    "worlds": {"core", "formats", "mdp", "pomdp"},
    "algorithm1": {"core", "mdp", "pomdp"},
    # verify runs the paper's experiment (rows X1–X5: Sarsa, the lifetime chain, Monte Carlo),
    # so it sits on top of rl; rl never imports verify.
    "verify": {"core", "formats", "mdp", "pomdp", "worlds", "algorithm1", "rl"},
    "rl": {"core", "formats", "mdp", "pomdp", "worlds", "algorithm1"},
    "sweep": {"core", "formats", "mdp", "pomdp", "worlds", "algorithm1", "verify", "rl"},
    # the `survival-em` command line sits on top of everything; no layer imports it
    "cli": {"core", "formats", "mdp", "pomdp", "worlds", "algorithm1", "verify", "rl", "sweep"},
}

#: Every public name of the flat 0.1 layout's ``survival_em.__all__``.
OLD_PUBLIC_NAMES = [
    "__version__", "SurvivalModel", "ModelError", "ModelFileError", "PolicyError", "HorizonError",
    "Policy", "as_policy", "markov_policy", "deterministic_policy", "observation_policy",
    "uniform_policy", "policy_table", "Evaluation", "ForwardMessages", "FreeEnergy", "evaluate",
    "state_marginals", "forward_messages", "backward_messages", "posterior_marginals",
    "free_energy", "ValueIteration", "SurvivalDP", "value_iteration", "survival_dp", "EStep",
    "EMRecord", "EMResult", "soft_bellman_e_step", "soft_bellman_e_step_discounted",
    "posterior_e_step", "m_step", "run_em", "paper_grid", "GridLayout", "save_model", "load_model",
]


def _modules():
    for path in sorted(PKG.rglob("*.py")):
        rel = path.relative_to(PKG).with_suffix("")
        parts = rel.parts
        yield ".".join(("survival_em", *parts)).removesuffix(".__init__"), parts, path


def _imports(path: Path):
    """Every ``survival_em.X`` module a file imports (at any depth: lazy imports count)."""
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom):
            assert node.level == 0, f"{path}: relative import (use survival_em.…)"
            if node.module and node.module.startswith("survival_em"):
                if node.module == "survival_em":
                    for alias in node.names:
                        yield f"survival_em.{alias.name}"
                else:
                    yield node.module
                    for alias in node.names:  # `from survival_em.pomdp import fsc`
                        yield f"{node.module}.{alias.name}"
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.startswith("survival_em"):
                    yield alias.name


def _layer(module: str) -> str | None:
    parts = module.split(".")
    return parts[1].removesuffix(".py") if len(parts) > 1 else None


@pytest.mark.parametrize("module, parts, path", list(_modules()), ids=lambda x: str(x))
def test_modules_import_only_from_lower_layers(module, parts, path):
    if len(parts) == 1 and parts[0] in ("__init__", "_version"):
        return  # the package root re-exports everything
    own = parts[0]
    allowed = ALLOWED[own] | {own, "_version"}
    for target in _imports(path):
        layer = _layer(target)
        assert layer in allowed, f"{module} imports {target}: layer {own!r} may use {sorted(allowed)}"


def test_no_module_is_longer_than_about_500_lines():
    long = {str(p.relative_to(PKG)): n for _, _, p in _modules()
            if (n := len(p.read_text(encoding="utf-8").splitlines())) > 550}
    assert not long, long


def test_every_subpackage_says_what_it_holds():
    for init in PKG.glob("*/__init__.py"):
        doc = ast.get_docstring(ast.parse(init.read_text(encoding="utf-8")))
        assert doc and len(doc) > 40, init


def test_module_import_graph_has_no_cycle():
    graph = {m: {t for t in _imports(p) if t != m} for m, _, p in _modules()}
    names = set(graph)
    state: dict[str, int] = {}

    def visit(node, stack):
        state[node] = 1
        for nxt in graph.get(node, ()):
            if nxt == "survival_em" or nxt not in names:
                continue
            if state.get(nxt) == 1:
                raise AssertionError(" -> ".join([*stack, node, nxt]))
            if nxt not in state:
                visit(nxt, [*stack, node])
        state[node] = 2

    for m in graph:
        if m not in state and m != "survival_em":
            visit(m, [])


@pytest.mark.parametrize("name", OLD_PUBLIC_NAMES)
def test_every_old_public_name_is_still_exported(name):
    assert name in survival_em.__all__
    assert getattr(survival_em, name) is not None


def test_every_exported_name_resolves():
    for name in survival_em.__all__:
        getattr(survival_em, name)
    for module, _, _ in _modules():
        if not module.endswith("__main__"):
            importlib.import_module(module)
