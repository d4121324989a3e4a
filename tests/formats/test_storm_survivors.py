"""Storm door behaviour the mutation run of survival_em.formats.storm found untested (issue 24,
item 6): each reader hands ``atol``, ``initial``, ``max_bytes`` and ``survival_reward`` through;
the row checks name the entry, state and choice of the first fault; the row-by-row read in
batches and with stormpy < 2's value methods; a state's valuation in its variables' order; the
self-loop of a kept row whose successors are all dropped; the fall-backs for an older stormpy.

The small fakes stand for the few stormpy attributes a function reads; the expected values are
derived from the layout each test builds."""

from __future__ import annotations

import json
import os
import re
from types import SimpleNamespace

import numpy as np
import pytest
import scipy.sparse as sp

from survival_em.core.resources import MemoryLimitError, estimate_run_memory
from survival_em.formats import FormatError, read_drn, read_jani, read_prism
from survival_em.formats import storm as storm_module

stormpy = pytest.importorskip("stormpy")
files = pytest.importorskip("stormpy.examples.files")


# -- files -------------------------------------------------------------------------------------


def _drn(tmp_path, body: str, name="m.drn", rewards: str = ""):
    """A DRN file with the header filled in from the ``state`` and ``action`` lines of body."""
    n_states = len(re.findall(r"^state ", body, flags=re.M))
    n_choices = len(re.findall(r"^\s*action ", body, flags=re.M))
    path = tmp_path / name
    path.write_text(f"@type: MDP\n@parameters\n\n{rewards}@nr_states\n{n_states}\n@nr_choices\n"
                    f"{n_choices}\n@model\n{body}", encoding="utf-8")
    return path


def _off_drn(tmp_path, excess: float):
    """State 0's only row sums to 1 + excess; state 1 is 'goal'."""
    return _drn(tmp_path, f"state 0 init\n\taction a\n\t\t0 : 0.5\n\t\t1 : {0.5 + excess!r}\n"
                          "state 1 goal\n\taction b\n\t\t1 : 1\n")


def _off_prism(tmp_path, excess: float):
    path = tmp_path / "off.pm"
    path.write_text("dtmc\nmodule m\n  x : [0..2] init 0;\n"
                    f"  [] x=0 -> 0.5:(x'=1) + {0.5 + excess!r}:(x'=2);\n  [] x>0 -> true;\n"
                    'endmodule\nlabel "two" = x=2;\n')
    return path


def _jani(tmp_path, second: float = 0.5, constant: bool = False):
    """A JANI DTMC: s = 0 moves to 1 or 2 with 0.5 and ``second``; s = 2 is ``"two"``."""
    def dest(value, p):
        return {"location": "l", "probability": {"exp": p},
                "assignments": [{"ref": "s", "value": value}]}
    model = {
        "jani-version": 1, "name": "m", "type": "dtmc", "features": [], "actions": [],
        "constants": [{"name": "K", "type": "int"}] if constant else [],
        "variables": [{"name": "s", "type": {"kind": "bounded", "base": "int", "lower-bound": 0,
                                             "upper-bound": 2}, "initial-value": 0}],
        "properties": [],
        "automata": [{"name": "a", "locations": [{"name": "l"}], "initial-locations": ["l"],
                      "variables": [],
                      "edges": [{"location": "l",
                                 "guard": {"exp": {"op": "=", "left": "s", "right": 0}},
                                 "destinations": [dest(1, 0.5), dest(2, second)]},
                                {"location": "l",
                                 "guard": {"exp": {"op": ">", "left": "s",
                                                   "right": "K" if constant else 0}},
                                 "destinations": [dest("s", 1)]}]}],
        "system": {"elements": [{"automaton": "a"}]},
    }
    path = tmp_path / "m.jani"
    path.write_text(json.dumps(model))
    return path


def _two_label(path):
    """death_label for the files above."""
    return {".drn": "goal", ".pm": "two", ".jani": None}[path.suffix]


# -- every reader hands its arguments through ---------------------------------------------------


READERS = {"prism": (read_prism, lambda t, e: _off_prism(t, e), "two"),
           "drn": (read_drn, lambda t, e: _off_drn(t, e), "goal")}


@pytest.mark.parametrize("which", sorted(READERS))
def test_atol_reaches_the_row_check(tmp_path, which):
    reader, make, label = READERS[which]
    path = make(tmp_path, 1e-9)                     # off by 1e-9: refused at the default 1e-12
    with pytest.raises(FormatError, match=r"sum to 1\.000000001"):
        reader(path, death_label=label)
    model = reader(path, death_label=label, atol=1e-6)
    assert model.n_states >= 2


def test_jani_atol_initial_and_max_bytes_reach_the_model(tmp_path):
    path = _jani(tmp_path, second=0.5 + 1e-9)
    with pytest.raises(FormatError, match=r"m\.jani`: Storm state 0 \[s=0 & _loc_a=0\], choice 0: "
                                          r"the successor probabilities sum to 1\.000000001"):
        read_jani(path, death_label="init")
    model = read_jani(path, death_label="init", atol=1e-6)
    assert model.n_states == 3
    with pytest.raises(MemoryLimitError):
        read_jani(path, death_label="init", atol=1e-6, max_bytes=1)
    initial = np.array([0.0, 0.25, 0.75])
    model = read_jani(path, death_label="init", atol=1e-6, initial=initial)
    np.testing.assert_array_equal(model.initial, initial)


@pytest.mark.parametrize("which", sorted(READERS))
def test_initial_and_max_bytes_reach_the_model(tmp_path, which):
    reader, make, label = READERS[which]
    path = make(tmp_path, 0.0)
    n = reader(path, death_label=label).n_states
    initial = np.zeros(n)
    initial[-1] = 1.0                               # Storm's initial state is 0
    np.testing.assert_array_equal(reader(path, death_label=label, initial=initial).initial, initial)
    with pytest.raises(MemoryLimitError, match=re.escape(f"loading `{path}` (S = {n}")):
        reader(path, death_label=label, max_bytes=1)


def test_drn_survival_reward_is_read(tmp_path):
    # Storm's DRN: `@reward_models` names them; `[r]` after a choice is its reward.
    path = _drn(tmp_path, "state 0 init\n\taction a [0.25]\n\t\t1 : 1\n\taction b [0.75]\n\t\t0 : 1\n"
                          "state 1 goal\n\taction c [1]\n\t\t1 : 1\n", rewards="@reward_models\np\n")
    model = read_drn(path, survival_reward="p")
    np.testing.assert_array_equal(model.survival, [[0.25, 0.75], [1.0, 1.0]])
    both = read_drn(path, survival_reward="p", death_label="goal")
    np.testing.assert_array_equal(both.survival, [[0.0, 0.75], [0.0, 0.0]])


def test_each_failure_names_the_file_and_what_failed(tmp_path):
    bad = tmp_path / "bad.jani"
    bad.write_text("{ not json")
    with pytest.raises(FormatError, match=rf"^`{re.escape(str(bad))}`: not a JANI model Storm "
                                          r"can parse: "):
        read_jani(bad, death_label="init")
    undefined = _jani(tmp_path, constant=True)
    with pytest.raises(FormatError, match=rf"^`{re.escape(str(undefined))}`: Storm cannot build "
                                          r"the model: "):
        read_jani(undefined, death_label="init")
    firewire = files.prism_mdp_firewire            # constants left undefined
    with pytest.raises(FormatError, match=rf"^`{re.escape(firewire)}`: Storm cannot build the "
                                          r"model: .*undefined constants"):
        read_prism(firewire, death_label="deadlock")
    with pytest.raises(FormatError, match=rf"^`{re.escape(firewire)}`: `constants` 'nope=1': "):
        read_prism(firewire, death_label="deadlock", constants="nope=1")
    missing = tmp_path / "missing.drn"
    with pytest.raises(FormatError, match=rf"^`path` {re.escape(repr(str(missing)))}: no such "
                                          r"file$"):
        read_drn(missing, death_label="x")


@pytest.mark.filterwarnings("ignore:.*Storm printed")
def test_a_drn_file_without_nr_choices_notes_the_labelled_reads_failure(tmp_path):
    path = tmp_path / "plain.drn"
    path.write_text("@type: MDP\n@parameters\n\n@nr_states\n2\n@model\nstate 0 init\n\taction a\n"
                    "\t\t1 : 1\nstate 1 goal\n\taction b\n\t\t1 : 1\n")
    note = read_drn(path, death_label="goal").metadata["choice_labels_unread"]
    assert note.startswith(f"`{path}`: not a DRN file Storm can read: ")


class _Stormpy:
    """stormpy with some attributes hidden or added."""

    def __init__(self, hide=(), **extra):
        self._hide, self._extra = set(hide), extra

    def __getattr__(self, name):
        if name in self._extra:
            return self._extra[name]
        if name in self._hide:
            raise AttributeError(name)
        return getattr(stormpy, name)


def _labelled_drn(tmp_path):
    return _drn(tmp_path, "state 0 init\n\taction go\n\t\t1 : 1\nstate 1 goal\n\taction stay\n"
                          "\t\t1 : 1\n")


def test_drn_parser_options_are_found_at_the_top_level_too(tmp_path, monkeypatch):
    options = stormpy.developer.DirectEncodingParserOptions
    proxy = _Stormpy(hide={"developer"}, DirectEncodingParserOptions=options)
    monkeypatch.setattr(storm_module, "import_stormpy", lambda: proxy)
    model = read_drn(_labelled_drn(tmp_path), death_label="goal")
    assert model.metadata["choice_labels"] == [["go"], ["stay"]]
    assert "choice_labels_unread" not in model.metadata


def test_a_stormpy_without_drn_parser_options_reads_without_labels_and_no_note(tmp_path,
                                                                             monkeypatch):
    monkeypatch.setattr(storm_module, "import_stormpy", lambda: _Stormpy(hide={"developer"}))
    model = read_drn(_labelled_drn(tmp_path), death_label="goal")
    assert list(model.action_labels) == ["choice 0"] and "choice_labels" not in model.metadata
    assert "choice_labels_unread" not in model.metadata
    np.testing.assert_array_equal(model.survival, [[0.0], [0.0]])


# -- where a fault is ----------------------------------------------------------------------------


def test_a_state_is_named_by_its_valuation_in_the_variables_index_order():
    y, x = SimpleNamespace(name="y", index=1), SimpleNamespace(name="x", index=0)
    values = {"x": 2, "y": 3}
    model = SimpleNamespace(has_state_valuations=lambda: True, state_valuations=SimpleNamespace(
        get_all_variables=lambda: [y, x], get_value=lambda s, var: values[var.name]))
    assert storm_module._where(model, 4) == "Storm state 4 [x=2 & y=3]"


@pytest.mark.parametrize("flag", [True, False])
def test_a_boolean_variable_is_named_bare_when_true_and_with_a_bang_when_false(tmp_path, flag):
    # Storm numbers the boolean b before the integer z (its index order, as _where shows them).
    path = tmp_path / "v.pm"
    guard = "b" if flag else "!b"
    path.write_text("dtmc\nmodule m\n  z : [0..2] init 0;\n"
                    f"  b : bool init {'false' if flag else 'true'};\n"
                    f"  [] z=0 & !({guard}) -> (b'=!b);\n"
                    f"  [] z=0 & {guard} -> 0.5:(z'=1) + 0.500001:(z'=2);\n  [] z>0 -> true;\n"
                    'endmodule\nlabel "two" = z=2;\n')
    shown = "b" if flag else "!b"
    with pytest.raises(FormatError, match=rf"`: Storm state 1 \[{re.escape(shown)} & z=0\], "
                                          r"choice 0: the successor"):
        read_prism(path, death_label="two")


def test_a_state_without_valuation_is_named_by_its_labels_or_alone(tmp_path):
    path = _drn(tmp_path, "state 0 init\n\taction a\n\t\t1 : 1\nstate 1 goal zone\n\taction b\n"
                          "\t\t1 : 0.75\n\t\t0 : 0.5\nstate 2\n\taction c\n\t\t2 : 1\n")
    with pytest.raises(FormatError, match=r"`: Storm state 1 \{goal, zone\}, choice 0: the "):
        read_drn(path, death_label="goal")
    path = _drn(tmp_path, "state 0 init\n\taction a\n\t\t1 : 1\nstate 1\n\taction b\n"
                          "\t\t1 : 0.75\n\t\t0 : 0.5\n", name="bare.drn")
    with pytest.raises(FormatError, match=r"bare\.drn`: Storm state 1, choice 0: the "):
        read_drn(path, death_label="init")


# -- the row checks, on the arrays they are given -------------------------------------------------

#: Two states: state 0 has one choice (row 0), state 1 two (rows 1 and 2); two entries a row.
_STARTS = np.array([0, 1, 3])
_STATE_OF_ROW = np.array([0, 1, 1])
_PLAIN = SimpleNamespace(nr_states=2, has_state_valuations=lambda: False,
                         labeling=SimpleNamespace(get_labels_of_state=lambda s: set()))


def _check(cols, vals, indptr=(0, 2, 4, 6), atol=1e-12, starts=_STARTS, state_of_row=_STATE_OF_ROW):
    storm_module._check_rows(_PLAIN, "f", np.asarray(indptr), np.asarray(cols), np.asarray(vals,
                             dtype=np.float64), np.asarray(state_of_row), np.asarray(starts), atol)


@pytest.mark.parametrize(("col", "val"), [(1, -0.5), (1, np.nan), (1, np.inf), (-1, 0.5), (2, 0.5)])
def test_the_first_entry_that_is_not_a_probability_of_a_state_is_named(col, val):
    # The fault is entry 4, the first of row 2 = state 1's choice 2 - starts[1] = 1.
    cols = [0, 1, 0, 1, col, 1]
    vals = [0.5, 0.5, 0.5, 0.5, val, 0.5]
    with pytest.raises(FormatError) as err:
        _check(cols, vals)
    assert str(err.value) == (f"`f`: Storm state 1, choice 1: the entry `{col} : {np.float64(val)!r}` "
                              "is not a probability of a state")


def test_the_worst_row_is_named_and_an_error_of_exactly_atol_passes():
    vals = [0.5, 0.5, 0.5, 0.25, 0.5, 0.5]           # row 1 (state 1, choice 0) sums to 0.75
    with pytest.raises(FormatError) as err:
        _check([0, 1] * 3, vals)
    assert str(err.value) == ("`f`: Storm state 1, choice 0: the successor probabilities sum to "
                              "0.75, not 1 (|error| 0.25 > atol 1e-12; nothing is renormalised)")
    _check([0, 1] * 3, vals, atol=0.25)               # |0.75 - 1| == 0.25 exactly: within
    vals = [0.5, 0.5, 0.5, 0.5, 0.5, 0.75]            # row 2: state 1's choice 1
    with pytest.raises(FormatError, match=r"^`f`: Storm state 1, choice 1: the successor "
                                          r"probabilities sum to 1\.25,"):
        _check([0, 1] * 3, vals)


def test_an_empty_last_row_sums_to_zero_and_no_rows_pass():
    with pytest.raises(FormatError, match=r"^`f`: Storm state 1, choice 1: the successor "
                                          r"probabilities sum to 0\.0, not 1"):
        _check([0, 1, 0, 1], [0.5] * 4, indptr=(0, 2, 4, 4))
    _check([], [], indptr=(0,), starts=[0], state_of_row=[])


# -- the row-by-row read -------------------------------------------------------------------------


class _Entry:
    def __init__(self, column, value, method):
        self.column = column
        self.value = (lambda: value) if method else value


def _matrix(rows, method=False):
    entries = [[_Entry(c, v, method) for c, v in row] for row in rows]
    return SimpleNamespace(nr_rows=len(rows), get_row=lambda r: entries[r])


ROWS = [[(0, 0.25), (2, 0.75)], [(1, 1.0)], [(0, 0.5), (1, 0.25), (2, 0.25)], [(2, 1.0)], [(1, 1.0)]]


@pytest.mark.parametrize("batch", [1, 2, 3, 1 << 15])
@pytest.mark.parametrize("method", [False, True], ids=["property", "method"])
def test_the_row_by_row_read_in_batches_is_the_csr_of_the_rows(monkeypatch, batch, method):
    monkeypatch.setattr(storm_module, "_ROW_BATCH", batch)
    indptr, cols, vals = storm_module._storm_csr(_matrix(ROWS, method))
    dense = np.zeros((len(ROWS), 3))
    for r, row in enumerate(ROWS):
        for c, v in row:
            dense[r, c] = v
    expected = sp.csr_array(dense)
    assert indptr.dtype == cols.dtype == np.int64 and vals.dtype == np.float64
    np.testing.assert_array_equal(indptr, expected.indptr)
    np.testing.assert_array_equal(cols, expected.indices)
    np.testing.assert_array_equal(vals, expected.data)


def test_the_row_by_row_read_of_one_entry_and_of_no_rows():
    indptr, cols, vals = storm_module._storm_csr(_matrix([[(0, 1.0)]], method=True))
    assert indptr.tolist() == [0, 1] and cols.tolist() == [0] and vals.tolist() == [1.0]
    indptr, cols, vals = storm_module._storm_csr(_matrix([]))
    assert indptr.tolist() == [0] and cols.shape == vals.shape == (0,)
    assert cols.dtype == np.int64 and vals.dtype == np.float64


# -- the survival model's rows ---------------------------------------------------------------------


def test_a_kept_row_whose_successors_are_all_dropped_is_a_self_loop(tmp_path):
    # State 0's choice a moves to the dead state 1 only (p = 0); b moves to state 2.
    path = _drn(tmp_path, "state 0 init\n\taction a\n\t\t1 : 1\n\taction b\n\t\t2 : 1\n"
                          "state 1 dead\n\taction c\n\t\t1 : 1\nstate 2\n\taction d\n\t\t2 : 1\n")
    model = read_drn(path, death_label="dead", drop_death=True)
    assert model.metadata["storm_states"] == [0, 2]
    np.testing.assert_array_equal(model.survival, [[0.0, 1.0], [1.0, 1.0]])
    dense = model.dense_transitions()                  # (A, S, S)
    np.testing.assert_array_equal(dense[0], [[1.0, 0.0], [0.0, 1.0]])
    np.testing.assert_array_equal(dense[1], [[0.0, 1.0], [0.0, 1.0]])


def test_a_last_state_no_row_moves_to_is_kept(tmp_path):
    path = _drn(tmp_path, "state 0\n\taction a\n\t\t1 : 1\nstate 1 goal\n\taction b\n\t\t1 : 1\n"
                          "state 2 init\n\taction c\n\t\t0 : 1\n")
    model = read_drn(path, death_label="goal")
    assert model.n_states == 3
    # State 0's one successor is dead (p = 0): it keeps Storm's row; nothing moves to state 2.
    np.testing.assert_array_equal(model.dense_transitions()[0], [[0, 1, 0], [0, 1, 0], [1, 0, 0]])


def test_the_size_check_is_the_models_share_at_horizon_zero():
    n_s, n_a, nnz = 50, 3, 400
    run = estimate_run_memory(n_s, n_a, 0, nnz)
    share = sum(v for k, v in run.terms.items() if k != "baseline")
    assert run.terms["baseline"] > 0 and estimate_run_memory(n_s, n_a, 1, nnz).bytes > run.bytes
    storm_module._check_size("f", n_s, n_a, nnz, share)
    with pytest.raises(MemoryLimitError, match=r"^loading `f` \(S = 50, A = 3, 400 transitions\)"):
        storm_module._check_size("f", n_s, n_a, nnz, share - 1)


# -- names -------------------------------------------------------------------------------------


def test_a_choice_with_two_labels_is_named_by_both_joined_by_a_comma(tmp_path):
    # A DTMC merges the commands of a state into its one choice, with both labels.
    path = tmp_path / "two.pm"
    path.write_text("dtmc\nmodule m\n  x : [0..1] init 0;\n  [b] x=0 -> (x'=1);\n"
                    "  [a] x=0 -> (x'=0);\n  [a] x=1 -> true;\nendmodule\n"
                    'label "one" = x=1;\n')
    model = read_prism(path, death_label="one")
    assert model.metadata["choice_labels"] == [["a,b"], ["a"]]


def test_per_state_choice_labels_are_kept_at_exactly_the_bound(tmp_path, monkeypatch):
    path = _drn(tmp_path, "state 0 init\n\taction go\n\t\t1 : 1\nstate 1\n\taction stay\n"
                          "\t\t1 : 1\n")
    monkeypatch.setattr(storm_module, "MAX_METADATA_STATES", 2)
    model = read_drn(path, death_label="init")
    assert model.metadata["choice_labels"] == [["go"], ["stay"]]
    assert "choice_labels_omitted" not in model.metadata


class _Var:
    def __init__(self, name, index, kind):
        self.name, self.index, self._kind = name, index, kind

    def has_boolean_type(self):
        return self._kind == "bool"

    def has_integer_type(self):
        return self._kind == "int"

    def has_rational_type(self):
        return self._kind == "rational"


class _Rational:
    """A value numpy can read only through float()."""

    def __init__(self, num, den):
        self.num, self.den = num, den

    def __float__(self):
        return self.num / self.den

    def __array__(self, *args, **kwargs):
        raise TypeError("not an array")


def _valued(variables, values, labels):
    valuations = SimpleNamespace(
        get_all_variables=lambda: list(variables),
        get_int64_values=lambda v: values[v.name], get_rational_values=lambda v: values[v.name],
        get_boolean_values=lambda v: values[v.name])
    n = 3
    labeling = SimpleNamespace(get_labels=lambda: set(labels), get_states=lambda lab: labels[lab])
    return SimpleNamespace(nr_states=n, has_state_valuations=lambda: True,
                           state_valuations=valuations, labeling=labeling)


def test_state_labels_of_every_variable_kind_and_a_skipped_one():
    big = 2 ** 53 + 1                                # not a float64: read as an integer
    variables = [_Var("r", 2, "rational"), _Var("n", 0, "int"), _Var("t", 1, "other")]
    values = {"n": [big, 0, -3], "r": [_Rational(1, 3), _Rational(1, 4), _Rational(0, 1)]}
    model = _valued(variables, values, {"": [1], "n": [0], "label:n": [2]})
    meta: dict = {}
    out = storm_module._state_labels(model, np.arange(3), meta)
    assert out.dtype.names == ("n", "r", "label:", "label:n", "label:label:n")
    assert out["n"].tolist() == [big, 0, -3] and out["n"].dtype == np.int64
    assert out["r"].tolist() == [1 / 3, 1 / 4, 0.0]
    assert out["label:"].tolist() == [False, True, False]
    # Labels in sorted order: "" -> "label:", "label:n" is free, "n" is taken twice over.
    assert out["label:n"].tolist() == [False, False, True]
    assert out["label:label:n"].tolist() == [True, False, False]
    assert meta["state_fields"] == {"variables": ["n", "r"],
                                    "labels": {"": "label:", "label:n": "label:n",
                                               "n": "label:label:n"},
                                    "skipped_variables": ["t"]}


# -- from_storm_model's own refusals ----------------------------------------------------------------


def test_the_model_kind_is_read_from_its_name_or_its_text():
    with pytest.raises(FormatError) as err:
        storm_module.from_storm_model(SimpleNamespace(model_type="ModelType.CTMC"), death_label="x")
    assert str(err.value) == ("`<storm>`: Storm built a CTMC: a survival model is discrete-time "
                              "(a DTMC or an MDP)")
    named = SimpleNamespace(model_type=SimpleNamespace(name="MA"))
    with pytest.raises(FormatError, match=r"^`<storm>`: Storm built a MA: "):
        storm_module.from_storm_model(named, death_label="x")


def test_without_a_death_the_refusal_says_how_to_name_one():
    with pytest.raises(FormatError) as err:
        storm_module.from_storm_model(SimpleNamespace())
    assert str(err.value) == ("`<storm>`: name the death: `death_label` (reaching a labelled state "
                              "is death) or `survival_reward` (a reward structure holding p(s, a))")


def test_a_pomdp_is_read_as_its_mdp(tmp_path):
    path = tmp_path / "p.pm"
    path.write_text("pomdp\nobservables o endobservables\nmodule m\n  x : [0..1] init 0;\n"
                    "  o : [0..1] init 0;\n  [a] x=0 -> 0.5:(x'=1)&(o'=1) + 0.5:(x'=0);\n"
                    "  [a] x=1 -> true;\nendmodule\nlabel \"one\" = x=1;\n")
    model = read_prism(path, death_label="one")
    assert "POMDP" in model.metadata["model_type"]
    assert model.survival[:, 0].tolist() == [0.5, 0.0]


def test_reward_structures_with_neither_kind_are_refused_by_name():
    rm = SimpleNamespace(has_state_action_rewards=False, has_state_rewards=False)
    model = SimpleNamespace(reward_models={"t": rm})
    with pytest.raises(FormatError) as err:
        storm_module._reward_survival(model, "f", "t", np.array([1]), lambda k: "?")
    assert str(err.value) == "`survival_reward` 't' of `f` has neither state nor state-action rewards"


# -- an older stormpy --------------------------------------------------------------------------------


def test_an_older_stormpy_builds_with_options_and_defines_constants_itself():
    calls = []
    old = SimpleNamespace(
        build_sparse_model_with_options=lambda what, options: calls.append(("build", what, options))
        or "model",
        parse_constants_string=lambda manager, text: calls.append(("parse", manager, text)) or "defs")
    assert storm_module._build(old, "program", "options") == "model"
    program = SimpleNamespace(expression_manager="manager",
                              define_constants=lambda defs: calls.append(("define", defs)) or "fixed")
    assert storm_module._constants(old, program, "N=3") == "fixed"
    assert storm_module._constants(old, program, "") is program
    assert calls == [("build", "program", "options"), ("parse", "manager", "N=3"), ("define", "defs")]


def test_builder_options_take_the_properties_and_model_or_the_formulas_alone():
    made = []

    class Options:
        def __init__(self, *args):
            made.append(args)

        def set_build_all_labels(self):
            made.append("labels")

        def set_build_all_reward_models(self):
            made.append("rewards")

        def set_build_choice_labels(self, on):
            made.append(("choices", on))

        def set_build_state_valuations(self, on):
            made.append(("valuations", on))

    storm_module._options(SimpleNamespace(BuilderOptions=Options), ["p"], "jani")
    assert made[0] == (["p"], "jani") and made[1:] == ["labels", "rewards", ("choices", True),
                                                        ("valuations", True)]

    class Formulas(Options):
        def __init__(self, *args):
            if len(args) != 1:
                raise TypeError("formulas only")
            made.append(args)

    made.clear()
    storm_module._options(SimpleNamespace(BuilderOptions=Formulas),
                          [SimpleNamespace(raw_formula="f")], "jani")
    assert made[0] == (["f"],) and made[1] == "labels"


# -- a JANI real variable (a transient reward) ------------------------------------------------------


def _jani_reward(tmp_path, second=0.5):
    """_jani with a transient real r: 0.25 at s = 0, else 1 (Storm's state reward "r")."""
    path = _jani(tmp_path, second)
    model = json.loads(path.read_text())
    model["variables"].append({"name": "r", "type": "real", "transient": True, "initial-value": 0})
    model["automata"][0]["locations"][0]["transient-values"] = [
        {"ref": "r", "value": {"op": "ite", "if": {"op": "=", "left": "s", "right": 0},
                               "then": 0.25, "else": 1}}]
    path.write_text(json.dumps(model))
    return path


def test_a_jani_real_variable_is_a_reward_a_field_and_part_of_a_states_name(tmp_path):
    # Storm stores it as a double, which its rational accessors refuse (once a RuntimeError).
    model = read_jani(_jani_reward(tmp_path), survival_reward="r")
    np.testing.assert_array_equal(model.survival[:, 0], [0.25, 1.0, 1.0])
    assert model.state_labels["r"].tolist() == [0.25, 1.0, 1.0]
    with pytest.raises(FormatError, match=r"`: Storm state 0 \[s=0 & _loc_a=0 & r=0\.25\], choice 0"):
        read_jani(_jani_reward(tmp_path, 0.5 + 1e-9), survival_reward="r")


# -- from_storm_model's metadata and checks ----------------------------------------------------------


def _padded_drn(tmp_path):
    """State 0 has three choices, state 1 one choice with two successors (padded twice)."""
    return _drn(tmp_path, "state 0 init\n\taction a\n\t\t1 : 1\n\taction b\n\t\t0 : 1\n\taction c\n"
                          "\t\t0 : 1\nstate 1 goal\n\taction d\n\t\t0 : 0.5\n\t\t1 : 0.5\n")


def test_the_metadata_names_the_file_format_type_and_storm_states(tmp_path):
    path = _labelled_drn(tmp_path)
    model = read_drn(path, death_label="goal")
    storm_type = str(stormpy.build_model_from_drn(str(path)).model_type)
    expected = {"name": "m.drn", "format": "storm", "source": str(path), "death_label": "goal",
                "survival_reward": None, "model_type": storm_type, "storm_states": [0, 1]}
    assert {k: model.metadata[k] for k in expected} == expected
    assert "choices" not in model.metadata and "padding" not in model.metadata   # no padding
    padded = read_drn(_padded_drn(tmp_path), death_label="goal")
    assert padded.metadata["choices"] == [3, 1]
    assert padded.metadata["padding"] == ("action j >= k at a state with k choices is a copy of "
                                          "its choice 0 (its successors, survival and label)")


def test_both_size_checks_see_max_bytes_and_the_first_counts_storms_transitions(tmp_path):
    path = _padded_drn(tmp_path)
    storm_nnz = 5                                     # the entries written above
    padded_nnz = 3 + 3 * 2                            # state 1's row of 2 repeated for A = 3

    def share(nnz):
        run = estimate_run_memory(2, 3, 0, nnz)
        return sum(v for k, v in run.terms.items() if k != "baseline")

    assert share(storm_nnz) < share(padded_nnz)
    with pytest.raises(MemoryLimitError, match=rf"^loading `{re.escape(str(path))}` \(S = 2, A = 3, "
                                               rf"{storm_nnz} transitions\)"):
        read_drn(path, death_label="goal", max_bytes=1)
    with pytest.raises(MemoryLimitError, match=rf"^loading `{re.escape(str(path))}` \(S = 2, A = 3, "
                                               rf"{padded_nnz} transitions\)"):
        read_drn(path, death_label="goal", max_bytes=share(storm_nnz))
    assert read_drn(path, death_label="goal", max_bytes=share(padded_nnz)).n_actions == 3


def test_an_initial_off_the_simplex_is_refused_naming_the_file_unless_within_atol(tmp_path):
    path = _labelled_drn(tmp_path)
    with pytest.raises(FormatError, match=rf"^`{re.escape(str(path))}`: `initial` sums to 1\.1, "):
        read_drn(path, death_label="goal", initial=[0.5, 0.6])
    model = read_drn(path, death_label="goal", initial=[0.5, 0.5 + 1e-9], atol=1e-6)
    np.testing.assert_array_equal(model.initial, [0.5, 0.5 + 1e-9])


def test_drop_death_refuses_the_first_dead_initial_state(tmp_path):
    # State 1 is dead but not initial, state 2 dead and initial: state 2 is named.
    path = _drn(tmp_path, "state 0\n\taction a\n\t\t1 : 1\nstate 1 dead\n\taction b\n\t\t1 : 1\n"
                          "state 2 init dead\n\taction c\n\t\t0 : 1\n")
    with pytest.raises(FormatError) as err:
        read_drn(path, death_label="dead", drop_death=True)
    assert str(err.value) == (f"`drop_death`: the initial Storm state 2 {{dead, init}} of `{path}` "
                              "carries the death label 'dead'")


# -- Storm's printed lines -----------------------------------------------------------------------------


def _printing(text, error=None):
    def call():
        os.write(2, text.encode())
        if error is not None:
            raise error
        return 5
    return call


def test_a_failure_keeps_what_storm_printed_beyond_its_message():
    text = "ERROR (a.cpp:1): boom\nWARN (b.cpp:2): first\n\n  INFO (c.cpp:3): second  \n"
    with pytest.raises(FormatError) as err:
        storm_module._storm_call("src", "what", _printing(text, RuntimeError(" boom ")))
    assert str(err.value) == ("`src`: what: boom (Storm printed: WARN (b.cpp:2): first | "
                              "INFO (c.cpp:3): second)")
    with pytest.raises(FormatError) as err:
        storm_module._storm_call("src", "what", _printing("ERROR (a.cpp:1): boom\n",
                                                          RuntimeError("boom")))
    assert str(err.value) == "`src`: what: boom"


def test_what_storm_printed_on_success_is_one_warning_at_the_readers_caller():
    def reader():
        return storm_module._storm_call("src", "what", _printing("WARN (b.cpp:2): one\ntwo\n"))

    with pytest.warns(UserWarning) as record:
        assert reader() == 5
    assert [str(w.message) for w in record] == ["`src`: Storm printed: WARN (b.cpp:2): one | two"]
    assert record[0].filename != storm_module.__file__      # told where the reader was called


def test_the_binary_export_writes_nothing_where_it_is_run(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    storm_model = stormpy.build_model(stormpy.parse_prism_program(files.prism_dtmc_die))
    assert storm_module._umb_csr(stormpy, storm_model) is not None
    assert list(tmp_path.iterdir()) == []
