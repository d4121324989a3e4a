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
    if parts == ("__init__",):
        return  # the package root re-exports everything
    own = parts[0]
    allowed = ALLOWED[own] | {own, "__version__"}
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


def test_the_version_is_the_one_pyproject_declares():
    pyproject = PKG.parent / "pyproject.toml"
    if not pyproject.exists():  # an installed copy without its source tree
        pytest.skip("no pyproject.toml beside the package")
    import tomllib

    assert survival_em.__version__ == tomllib.loads(pyproject.read_text())["project"]["version"]


def test_every_exported_name_resolves():
    for name in survival_em.__all__:
        getattr(survival_em, name)
    for module, _, _ in _modules():
        if not module.endswith("__main__"):
            importlib.import_module(module)


# ---------------------------------------------------------------------------------------
# package-level privacy: what one subpackage offers the others is public
# ---------------------------------------------------------------------------------------
#: The public methods of a named tuple that happen to start with an underscore.
NAMEDTUPLE_API = {"_replace", "_asdict", "_fields", "_make", "_field_defaults"}


def _private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def _room(parts: tuple[str, ...]) -> str:
    """The subpackage a module belongs to (a top-level module is a room of its own)."""
    return parts[0].removesuffix(".py")


def private_imports(source: str, room: str) -> list[str]:
    """Each import of a private module or name from another subpackage, as ``line: text``."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("survival_em"):
            path = node.module.split(".")[1:]
            names = [a.name for a in node.names]
            there = path[0] if path else (names[0] if len(names) == 1 else "")
            if there != room and any(map(_private, path + names)):
                found.append(f"{node.lineno}: from {node.module} import {', '.join(names)}")
        elif isinstance(node, ast.Import):
            for alias in node.names:
                path = alias.name.split(".")[1:]
                if alias.name.startswith("survival_em.") and path[0] != room and any(map(_private, path)):
                    found.append(f"{node.lineno}: import {alias.name}")
    return found


def _defined_here(tree: ast.AST) -> set[str]:
    """Private names a module defines: its functions, classes, assignments, and the attributes
    its own methods set on ``self``."""
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            names.add(node.name)
        elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
            names.add(node.id)
        elif isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store):
            names.add(node.attr)
        elif (isinstance(node, ast.Assign) and any(isinstance(x, ast.Name) and x.id == "__slots__"
                                                   for x in node.targets)):
            names.update(c.value for c in ast.walk(node.value)
                         if isinstance(c, ast.Constant) and isinstance(c.value, str))
    return {n for n in names if _private(n)}


def foreign_private_reads(source: str) -> list[str]:
    """Each ``x._name`` (x not ``self``/``cls``) where ``_name`` is not defined in this module:
    a read of another module's or class's private attribute."""
    tree = ast.parse(source)
    own = _defined_here(tree) | NAMEDTUPLE_API
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and _private(node.attr) and node.attr not in own:
            if not (isinstance(node.value, ast.Name) and node.value.id in ("self", "cls")):
                found.append(f"{node.lineno}: {ast.unparse(node)}")
    return found


@pytest.mark.parametrize("module, parts, path", list(_modules()), ids=lambda x: str(x))
def test_no_private_name_crosses_a_subpackage_boundary(module, parts, path):
    found = private_imports(path.read_text(encoding="utf-8"), _room(parts))
    assert not found, f"{module} imports private names of another subpackage: {found}"


@pytest.mark.parametrize("module, parts, path", list(_modules()), ids=lambda x: str(x))
def test_no_module_reads_another_modules_private_attributes(module, parts, path):
    found = foreign_private_reads(path.read_text(encoding="utf-8"))
    assert not found, f"{module} reads private attributes it does not define: {found}"


def test_the_privacy_checks_catch_a_planted_crossing():
    crossing = ("from survival_em.core import _kernels\n"
                "from survival_em.core.model import _fmt_index\n"
                "from survival_em.mdp._forward import step\n"
                "import survival_em.core._x\n")
    assert len(private_imports(crossing, "rl")) == 4
    assert private_imports(crossing, "core") == [  # core's own rooms may share
        "3: from survival_em.mdp._forward import step"]
    assert private_imports("from survival_em.mdp import _forward\n", "mdp") == []
    assert private_imports("from survival_em import __version__\n", "rl") == []
    reads = "def f(model, r):\n    r._asdict()\n    return model._backward_op\n"
    assert foreign_private_reads(reads) == ["3: model._backward_op"]
    own = "class A:\n    def __init__(self):\n        self._x = 1\n\ndef g(a):\n    return a._x\n"
    assert foreign_private_reads(own) == []
    slots = "class B:\n    __slots__ = ('_y',)\n\ndef h(b):\n    return b._y\n"
    assert foreign_private_reads(slots) == []
    # a string that happens to spell the name does not excuse the read
    spelled = "KEY = '_backward_op'\ndef f(model):\n    return model._backward_op\n"
    assert foreign_private_reads(spelled) == ["3: model._backward_op"]
