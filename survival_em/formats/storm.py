"""PRISM, JANI and DRN models through Storm (stormpy), as survival MDPs.

Storm builds the explicit MDP (or DTMC: one choice per state); the user names the death:

* ``death_label="L"``: reaching a state labelled L is death. A state in L has survival 0
  (it is dead already); from s ∉ L,

      p(s, a)      = Σ_{s' ∉ L} P(s'|s,a),
      P(s' | s, a) = P(s'|s,a) / p(s, a)   for s' ∉ L   (the next state given survival),

  so log W₀(s) of :func:`~survival_em.mdp.planning.survival_dp` over T steps is
  log(1 − Pmin_s[F≤T "L"]) on every state. A row with p(s, a) = 0 keeps Storm's own P.
* ``survival_reward="name"``: the reward structure ``name`` holds p(s, a) ∈ [0, 1] (its
  state-action rewards, else its state rewards), multiplied into the above when both are given.

**Rounding.** Every Storm row must sum to 1 within ``atol`` (default 1e-12, as every row of a
model); a larger error, either way, raises :class:`FormatError` naming the file, the Storm state,
its valuation and the choice (Storm's DRN parser checks nothing). Within it: a row with no
successor in L survives with p = 1 exactly and keeps Storm's numbers (no renormalisation), and a
float sum Σ_{s' ∉ L} P above 1 (only ever by rounding, as in stormpy's ``leader-3-5.pm``, whose
sums of five 1/5 are 1 + 7e-16) is 1 exactly.

**Choices and padding.** Storm's states have different numbers of choices; the model has A = the
most of a state kept. At a state with k < A choices, action j ≥ k is a copy of its choice 0
(same successors and survival), which changes no optimum (a maximum over repeated choices is the
same) and adds no behaviour; ``metadata["choices"]`` lists each state's k when any was padded.

**Action labels.** A choice's label is its set of Storm choice labels (PRISM/JANI action names,
DRN ``action`` names) sorted and joined by ``","``; "" when unlabelled (a DTMC's one choice
carries every command it merges). ``action_labels[j]`` is the label of the j-th choice of every
state with more than j choices, if they all agree and it is not ""; else ``"choice j"`` (with a
space: never a Storm name). A padded action is a copy of choice 0, label included. When the
labels disagree at some j, ``metadata["choice_labels"][i]`` lists those of state i's own k
choices, for at most :data:`MAX_METADATA_STATES` states; above, ``metadata["choice_labels_omitted"]``
says they are not kept.

**State labels.** ``state_labels`` is a structured array, one record per state: a field per
Storm variable holding its value (the state valuation, PRISM ``x=2 & y=3``, when Storm has one;
int64, bool or float64, in Storm's order), then a bool field per Storm label (atomic
proposition: ``init``, the PRISM/DRN labels, JANI property expressions) saying whether the state
carries it. A label whose name is a variable's is the field ``"label:NAME"``;
``metadata["state_fields"]`` maps both kinds to their fields.

States and their order are Storm's; the initial distribution is uniform over Storm's initial
states unless ``initial`` is given. The transitions are built as sparse matrices, linear in the
non-zeros, after :func:`~survival_em.core.resources.check_memory` allows their size (``max_bytes``;
else :class:`~survival_em.core.resources.MemoryLimitError`). What Storm's C++ logger prints (on file
descriptors 1 and 2, so briefly for the whole process) is captured: part of the
:class:`FormatError` on a failure, a warning otherwise. stormpy is optional
(``pip install survival-em[storm]``).

:func:`read_drn` reads back :func:`survival_em.formats.drn.to_drn` with ``death_label="dead",
drop_death=True``: the same model and action labels, to the rounding of p·P/p (about 1e-16).
"""

from __future__ import annotations

import json
import os
import re
import tarfile
import tempfile
import warnings
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from survival_em.core.errors import ModelError
from survival_em.core.model import ROW_SUM_ATOL, SurvivalModel
from survival_em.core.resources import MemoryEstimate, check_memory, estimate_run_memory
from survival_em.formats._errors import FormatError
from survival_em.formats.drn import _storm_output, import_stormpy

__all__ = ["read_prism", "read_jani", "read_drn", "from_storm_model", "MAX_METADATA_STATES"]

#: Above this many states the per-state choice labels are not copied into ``metadata``.
MAX_METADATA_STATES = 100_000
#: Storm rows read per batch (bounds the Python objects alive at once).
_ROW_BATCH = 1 << 15
_LOG_PREFIX = re.compile(r"^(?:ERROR|WARN|INFO|DEBUG|TRACE)\s*\([^)]*\):\s*")


def _storm_call(source: str, what: str, call):
    """``call()`` with Storm's output captured: a failure is one :class:`FormatError` naming
    ``source`` (with the lines Storm printed that its exception does not repeat)."""
    failure = None
    with _storm_output() as printed:
        try:
            result = call()
        except MemoryError:
            raise
        except Exception as err:  # stormpy raises RuntimeError, StormError, ...
            failure = err
    lines = [ln.strip() for ln in "".join(printed).splitlines() if ln.strip()]
    if failure is not None:
        message = str(failure).strip()
        extra = [ln for ln in lines if _LOG_PREFIX.sub("", ln) not in message]
        note = f" (Storm printed: {' | '.join(extra)})" if extra else ""
        raise FormatError(f"`{source}`: {what}: {message}{note}") from None
    if lines:
        warnings.warn(f"`{source}`: Storm printed: {' | '.join(lines)}", stacklevel=3)
    return result


# -- reading Storm's model ------------------------------------------------------------------------


def _where(storm_model, s: int) -> str:
    """'Storm state s [x=2 & y=3]' (its valuation), else with its labels."""
    text = f"Storm state {s}"
    if storm_model.has_state_valuations():  # PRISM's syntax (Storm's to_string drops true bools)
        valuations = storm_model.state_valuations
        parts = []
        for var in sorted(valuations.get_all_variables(), key=lambda v: v.index):
            try:
                value = valuations.get_value(s, var)
            except RuntimeError:  # a JANI real stored as a double (e.g. a transient reward)
                value = valuations.get_double_value(s, var)
            parts.append((var.name if value else f"!{var.name}") if isinstance(value, bool)
                         else f"{var.name}={value}")
        return f"{text} [{' & '.join(parts)}]"
    labels = sorted(storm_model.labeling.get_labels_of_state(s))
    return f"{text} {{{', '.join(labels)}}}" if labels else text


def _storm_csr(matrix) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(indptr, columns, values) of Storm's sparse matrix, row by row, in batches."""
    n_rows = matrix.nr_rows
    lengths = np.zeros(n_rows, dtype=np.int64)
    cols, vals = [], []
    get_row = matrix.get_row
    for r0 in range(0, n_rows, _ROW_BATCH):
        pairs: list = []
        extend = pairs.extend
        for r in range(r0, min(r0 + _ROW_BATCH, n_rows)):
            before = len(pairs)
            extend([(e.column, e.value) for e in get_row(r)])
            lengths[r] = len(pairs) - before
        if pairs and callable(pairs[0][1]):  # pragma: no cover - stormpy < 2: value() a method
            pairs = [(c, v()) for c, v in pairs]
        block = np.array(pairs, dtype=np.float64).reshape(-1, 2)
        cols.append(block[:, 0].astype(np.int64))
        vals.append(block[:, 1])
    indptr = np.zeros(n_rows + 1, dtype=np.int64)
    np.cumsum(lengths, out=indptr[1:])
    return indptr, np.concatenate(cols or [np.zeros(0, np.int64)]), np.concatenate(vals or [[]])


_UMB = {"choice-to-branches.bin": "<u8", "branch-to-target.bin": "<u8",
        "branch-to-probability.bin": "<f8"}


def _umb_csr(stormpy, storm_model):
    """:func:`_storm_csr` from Storm's binary UMB export to a temporary file (no loop in Python:
    ~10x faster), or None where this stormpy has none or the archive is not as expected."""
    storage = getattr(getattr(stormpy, "developer", None), "storage", None)
    matrix = storm_model.transition_matrix
    try:
        options = storage.UmbExportOptions()
        options.compression = storage.CompressionMode.NO_COMPRESSION
        with tempfile.TemporaryDirectory() as tmp, _storm_output():
            path = os.path.join(tmp, "model.umb")
            storage.to_archive(storage.sparse_model_to_umb(storm_model, options), path, options)
            with tarfile.open(path) as archive:
                index = json.loads(archive.extractfile("index.json").read())
                raw = {n: np.frombuffer(archive.extractfile(n).read(), dtype=d) for n, d in _UMB.items()}
    except (AttributeError, KeyError, OSError, RuntimeError, TypeError, ValueError, tarfile.TarError):
        return None
    indptr, cols, vals = (raw[n] for n in _UMB)
    double = index.get("transition-system", {}).get("branch-probability-type") == {
        "size": 64, "type": "double"}
    if not (double and indptr.size == matrix.nr_rows + 1 and indptr[0] == 0
            and indptr[-1] == cols.size == vals.size == matrix.nr_entries
            and (np.diff(indptr.astype(np.int64)) >= 0).all()
            and (cols < storm_model.nr_states).all()):
        return None
    return indptr.astype(np.int64), cols.astype(np.int64), vals.copy()


def _group_starts(storm_model) -> np.ndarray:
    """Row of each state's first choice, length S + 1 (a DTMC: one row per state)."""
    starts = getattr(storm_model, "nondeterministic_choice_indices", None)
    return np.arange(storm_model.nr_states + 1) if starts is None else np.asarray(list(starts))


def _check_rows(storm_model, source, indptr, cols, vals, state_of_row, starts, atol) -> None:
    def fail(r, what):
        s = int(state_of_row[r])
        raise FormatError(f"`{source}`: {_where(storm_model, s)}, choice {r - int(starts[s])}: "
                          f"{what}")

    bad = ~np.isfinite(vals) | (vals < 0) | (cols < 0) | (cols >= storm_model.nr_states)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        fail(int(np.searchsorted(indptr, k, side="right") - 1),
             f"the entry `{int(cols[k])} : {vals[k]!r}` is not a probability of a state")
    sums = np.bincount(np.repeat(np.arange(indptr.size - 1), np.diff(indptr)), weights=vals,
                       minlength=indptr.size - 1)
    err = np.abs(sums - 1.0)
    worst = int(np.argmax(err)) if err.size else 0
    if err.size and err[worst] > atol:
        fail(worst, f"the successor probabilities sum to {float(sums[worst])!r}, not 1 (|error| "
                    f"{err[worst]:.3g} > atol {atol:g}; nothing is renormalised)")


def _reward_survival(storm_model, source, name: str, choices_of, where_row) -> np.ndarray:
    """p(s, c) of the reward structure ``name``, one per Storm row."""
    if name not in storm_model.reward_models:
        raise FormatError(f"`survival_reward` {name!r}: `{source}` has the reward structures "
                          f"{sorted(storm_model.reward_models)}")
    rm = storm_model.reward_models[name]
    if rm.has_state_action_rewards:
        flat = np.asarray(rm.state_action_rewards, dtype=np.float64)
    elif rm.has_state_rewards:
        flat = np.repeat(np.asarray(rm.state_rewards, dtype=np.float64), choices_of)
    else:
        raise FormatError(f"`survival_reward` {name!r} of `{source}` has neither state nor "
                          "state-action rewards")
    bad = ~((flat >= 0) & (flat <= 1))
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise FormatError(f"`survival_reward` {name!r} of `{source}`: {where_row(k)} holds "
                          f"{flat[k]!r}, not a survival probability in [0, 1]")
    return flat


def _bit_indices(bits) -> np.ndarray:
    return np.fromiter(iter(bits), dtype=np.int64)


# -- names ------------------------------------------------------------------------------------


def _choice_label_ids(storm_model, n_rows: int) -> tuple[np.ndarray, list[str]]:
    """Per Storm row the index of its label in the returned list ("" when unlabelled)."""
    labeling = storm_model.choice_labeling if storm_model.has_choice_labeling() else None
    names = sorted(labeling.get_labels()) if labeling is not None else []
    if not names:
        return np.zeros(n_rows, dtype=np.int64), [""]
    mask = np.zeros((n_rows, len(names)), dtype=bool)
    for j, name in enumerate(names):
        mask[_bit_indices(labeling.get_choices(name)), j] = True
    packed = np.packbits(mask, axis=1)
    keys, ids = np.unique(packed, axis=0, return_inverse=True)
    labels = [",".join(n for n, on in zip(names, bits, strict=True) if on)
              for bits in np.unpackbits(keys, axis=1, count=len(names)).astype(bool)]
    return ids.reshape(-1).astype(np.int64), labels


def _action_names(storm_model, starts, keep, n_a: int, meta: dict) -> list[str]:
    """``action_labels`` by the rule of the module docstring; fills ``meta`` with the per-state
    choice labels when these say more."""
    ids, labels = _choice_label_ids(storm_model, int(starts[-1]))
    k = np.diff(starts)[keep]
    first = starts[keep]
    names, uniform = [], True
    for j in range(n_a):
        at = ids[first[k > j] + j]
        same = at.size > 0 and bool(np.all(at == at[0]))
        names.append(labels[at[0]] if same and labels[at[0]] else f"choice {j}")
        uniform &= same
    if not uniform:
        if keep.size <= MAX_METADATA_STATES:
            meta["choice_labels"] = [[labels[i] for i in ids[a:b].tolist()]
                                     for a, b in zip(first.tolist(), (first + k).tolist(), strict=True)]
        else:
            meta["choice_labels_omitted"] = (f"{keep.size} states > MAX_METADATA_STATES "
                                             f"{MAX_METADATA_STATES}: per-state choice labels not kept")
    return names


def _valuation_columns(storm_model, skipped: list) -> list[tuple[str, np.ndarray]]:
    """(name, values) per Storm variable of type bool, int or rational; others go to ``skipped``."""
    if not storm_model.has_state_valuations():
        return []
    valuations = storm_model.state_valuations
    out = []
    for var in sorted(valuations.get_all_variables(), key=lambda v: v.index):
        for test, read, dtype in (("has_boolean_type", "get_boolean_values", bool),
                                  ("has_integer_type", "get_int64_values", np.int64),
                                  ("has_rational_type", "get_rational_values", np.float64)):
            if getattr(var, test)():
                try:
                    values = getattr(valuations, read)(var)
                except RuntimeError:  # a JANI real stored as a double (e.g. a transient reward)
                    if dtype is not np.float64:
                        raise
                    values = valuations.get_double_values(var)
                if dtype is bool:  # a BitVector of the states where it holds
                    column = np.zeros(storm_model.nr_states, dtype=bool)
                    column[_bit_indices(values)] = True
                else:  # a list; rationals exact, made float64
                    column = np.array([float(x) for x in values] if dtype is np.float64 else values,
                                      dtype=dtype)
                out.append((var.name, column))
                break
        else:
            skipped.append(var.name)
    return out


def _state_labels(storm_model, keep: np.ndarray, meta: dict):
    """The structured ``state_labels`` of the module docstring (None without variables or labels)."""
    skipped: list[str] = []
    columns = _valuation_columns(storm_model, skipped)
    variables = [name for name, _ in columns]
    used, label_fields = set(variables), {}
    for label in sorted(storm_model.labeling.get_labels()):
        field = label or "label:"
        while field in used:
            field = f"label:{field}"
        used.add(field)
        mask = np.zeros(storm_model.nr_states, dtype=bool)
        mask[_bit_indices(storm_model.labeling.get_states(label))] = True
        columns.append((field, mask))
        label_fields[label] = field
    meta["state_fields"] = {"variables": variables, "labels": label_fields}
    if skipped:
        meta["state_fields"]["skipped_variables"] = skipped
    if not columns:
        return None
    out = np.zeros(keep.size, dtype=[(name, col.dtype) for name, col in columns])
    for name, col in columns:
        out[name] = col[keep]
    return out


# -- the survival model -----------------------------------------------------------------------


def _check_size(source: str, n_s: int, n_a: int, nnz: int, max_bytes) -> None:
    """The model's share of :func:`estimate_run_memory` at T = 0 (the interpreter's baseline
    is already spent) must fit in ``max_bytes`` (None: the memory available)."""
    run = estimate_run_memory(n_s, n_a, 0, nnz)
    terms = {k: v for k, v in run.terms.items() if k != "baseline"}
    check_memory(MemoryEstimate(sum(terms.values()), terms), max_bytes,
                 f"loading `{source}` (S = {n_s}, A = {n_a}, {nnz} transitions)")


def from_storm_model(storm_model, *, death_label: str | None = None,
                     survival_reward: str | None = None, initial=None, drop_death: bool = False,
                     source: str = "<storm>", atol: float = ROW_SUM_ATOL,
                     max_bytes: float | None = None, metadata=None) -> SurvivalModel:
    """The survival MDP of a stormpy sparse MDP or DTMC (see the module docstring).

    ``drop_death=True`` leaves the states of ``death_label`` out (none may be initial): the
    model then has Storm's other states, in order (``metadata["storm_states"]``).
    ``max_bytes``: bytes the model may take (None: what the machine has; inf: no check).
    ``metadata``: further JSON facts, added to the reader's.
    """
    if death_label is None and survival_reward is None:
        raise FormatError(f"`{source}`: name the death: `death_label` (reaching a labelled state "
                          "is death) or `survival_reward` (a reward structure holding p(s, a))")
    kind = getattr(storm_model.model_type, "name", str(storm_model.model_type).split(".")[-1])
    if kind not in ("DTMC", "MDP", "POMDP"):
        raise FormatError(f"`{source}`: Storm built a {kind}: a survival model is discrete-time "
                          "(a DTMC or an MDP)")
    n_storm = storm_model.nr_states
    starts = _group_starts(storm_model)
    choices_of = np.diff(starts)
    _check_size(source, n_storm, int(choices_of.max()), storm_model.transition_matrix.nr_entries,
                max_bytes)
    indptr, cols, vals = _umb_csr(import_stormpy(), storm_model) or _storm_csr(storm_model.transition_matrix)
    state_of_row = np.repeat(np.arange(n_storm), choices_of)
    _check_rows(storm_model, source, indptr, cols, vals, state_of_row, starts, atol)

    def where_row(r):
        s = int(state_of_row[r])
        return f"{_where(storm_model, s)}, choice {r - int(starts[s])}"

    dead = np.zeros(n_storm, bool)
    if death_label is not None:
        labels = storm_model.labeling.get_labels()
        if death_label not in labels:
            raise FormatError(f"`death_label` {death_label!r}: `{source}` has the labels "
                              f"{sorted(labels)}")
        dead[_bit_indices(storm_model.labeling.get_states(death_label))] = True
    q = (_reward_survival(storm_model, source, survival_reward, choices_of, where_row)
         if survival_reward else np.ones(state_of_row.size))
    if initial is None:
        initial = np.zeros(n_storm)
        initial[list(storm_model.initial_states)] = 1.0 / len(storm_model.initial_states)
    initial = np.asarray(initial, dtype=np.float64)
    if initial.shape != (n_storm,):
        raise FormatError(f"`initial` has shape {initial.shape}: `{source}` has {n_storm} states")
    keep = np.flatnonzero(~dead) if drop_death else np.arange(n_storm)
    if drop_death and (initial[dead] > 0).any():
        s = int(np.flatnonzero(dead & (initial > 0))[0])
        raise FormatError(f"`drop_death`: the initial {_where(storm_model, s)} of `{source}` "
                          f"carries the death label {death_label!r}")
    rows_csr, surv_row = _survival_rows(indptr, cols, vals, dead, state_of_row, keep, n_storm)
    surv_row = surv_row * q
    n_a = int(choices_of[keep].max())        # A: the most choices of a state kept
    # The model's row s*A + a is Storm's row of choice a at s, or of choice 0 (padding).
    a = np.arange(n_a)
    src = (starts[keep][:, None] + np.where(a < choices_of[keep][:, None], a, 0)).reshape(-1)
    _check_size(source, keep.size, n_a, int(np.diff(rows_csr.indptr)[src].sum()), max_bytes)
    meta = {"name": Path(source).name, "format": "storm", "source": str(source),
            "death_label": death_label, "survival_reward": survival_reward,
            "model_type": str(storm_model.model_type), "storm_states": keep.tolist(),
            **(metadata or {})}
    if (choices_of[keep] < n_a).any():
        meta["choices"] = choices_of[keep].tolist()
        meta["padding"] = ("action j >= k at a state with k choices is a copy of its choice 0 "
                           "(its successors, survival and label)")
    action_labels = _action_names(storm_model, starts, keep, n_a, meta)
    state_labels = _state_labels(storm_model, keep, meta)
    try:
        return SurvivalModel(rows_csr[src], surv_row[src].reshape(keep.size, n_a), initial[keep],
                             state_labels=state_labels, action_labels=action_labels,
                             metadata=meta, atol=atol)
    except ModelError as exc:  # pragma: no cover - the checks above come first
        raise FormatError(f"`{source}`: {exc}") from None


def _survival_rows(indptr, cols, vals, dead, state_of_row, keep, n_storm):
    """The (rows, S_kept) CSR of the next state given survival and p per Storm row.

    A live state's row keeps its entries to live states, divided by p = their sum when some
    successor is dead (p = 1 exactly when none is; a sum above 1 by rounding is 1); a dead
    state's row, or a row with p = 0, keeps Storm's own P, and a self-loop replaces it when that
    moves to a dropped state (p = 0: never used).
    """
    n_rows = indptr.size - 1
    row = np.repeat(np.arange(n_rows), np.diff(indptr))
    to_dead = dead[cols]
    live = ~dead[state_of_row]
    alive_sum = np.bincount(row, weights=np.where(to_dead, 0.0, vals), minlength=n_rows)
    has_dead = np.bincount(row, weights=to_dead, minlength=n_rows) > 0
    p = np.where(live, np.where(has_dead, np.minimum(alive_sum, 1.0), 1.0), 0.0)
    own = ~live | (alive_sum == 0)              # rows that keep Storm's P
    take = own[row] | ~to_dead
    denom = np.where(has_dead & ~own, alive_sum, 1.0)
    new_index = np.full(n_storm, -1, dtype=np.int64)
    new_index[keep] = np.arange(keep.size)
    r, c, v = row[take], new_index[cols[take]], vals[take] / denom[row[take]]
    lost = np.zeros(n_rows, bool)
    lost[r[c < 0]] = True
    if lost.any():
        if (p[lost] > 0).any():  # pragma: no cover - only dead states are dropped
            raise FormatError(f"a live row {int(np.flatnonzero(lost & (p > 0))[0])} moves to a "
                              "dropped state")
        ok = ~lost[r]
        fix = np.flatnonzero(lost & (new_index[state_of_row] >= 0))
        r = np.r_[r[ok], fix]
        c = np.r_[c[ok], new_index[state_of_row[fix]]]
        v = np.r_[v[ok], np.ones(fix.size)]
    matrix = sp.csr_array((v, (r, c)), shape=(n_rows, keep.size))
    matrix.sort_indices()
    return matrix, p


# -- the readers --------------------------------------------------------------------------------


def _options(stormpy, properties=None, description=None):
    """Builder options: every label and reward model, the choice labels, the state valuations."""
    if properties is None:
        options = stormpy.BuilderOptions()
    else:
        try:
            options = stormpy.BuilderOptions(properties, description)
        except TypeError:  # pragma: no cover - stormpy < 2 takes formulas only
            options = stormpy.BuilderOptions([p.raw_formula for p in properties])
    options.set_build_all_labels()
    options.set_build_all_reward_models()
    options.set_build_choice_labels(True)
    options.set_build_state_valuations(True)
    return options


def _build(stormpy, what, options):
    if hasattr(stormpy, "build_sparse_model_with_options"):  # pragma: no cover - stormpy < 2
        return stormpy.build_sparse_model_with_options(what, options)
    return stormpy.build_model(what, options=options)


def _constants(stormpy, program, constants: str | None):
    if not constants:
        return program
    if hasattr(stormpy, "instantiate_constants"):
        return stormpy.instantiate_constants(program, constants)[0]
    return program.define_constants(  # pragma: no cover - stormpy < 2
        stormpy.parse_constants_string(program.expression_manager, constants))


def read_prism(path: str | os.PathLike, *, death_label: str | None = None,
               survival_reward: str | None = None, constants: str | None = None,
               initial=None, atol: float = ROW_SUM_ATOL,
               max_bytes: float | None = None) -> SurvivalModel:
    """A PRISM MDP/DTMC file (``.prism``, ``.nm``, ``.pm``); ``constants``: e.g. ``"N=3,K=2"``."""
    stormpy, source = import_stormpy(), str(path)

    program = _storm_call(source, "not a PRISM program Storm can parse",
                          lambda: stormpy.parse_prism_program(source))
    program = _storm_call(source, f"`constants` {constants!r}",
                          lambda: _constants(stormpy, program, constants))
    model = _storm_call(source, "Storm cannot build the model",
                        lambda: _build(stormpy, program, _options(stormpy)))
    return from_storm_model(model, death_label=death_label, survival_reward=survival_reward,
                            initial=initial, source=source, atol=atol, max_bytes=max_bytes)


def read_jani(path: str | os.PathLike, *, death_label: str | None = None,
              survival_reward: str | None = None, initial=None,
              atol: float = ROW_SUM_ATOL, max_bytes: float | None = None) -> SurvivalModel:
    """A JANI model file (``.jani``), built with the file's own properties, so that their
    atomic expressions are labels too (e.g. ``"((s = 7) & (d = 6))"`` in stormpy's die.jani)."""
    stormpy, source = import_stormpy(), str(path)
    jani, properties = _storm_call(source, "not a JANI model Storm can parse",
                                   lambda: stormpy.parse_jani_model(source))
    model = _storm_call(source, "Storm cannot build the model",
                        lambda: _build(stormpy, jani, _options(stormpy, properties, jani)))
    return from_storm_model(model, death_label=death_label, survival_reward=survival_reward,
                            initial=initial, source=source, atol=atol, max_bytes=max_bytes)


def read_drn(path: str | os.PathLike, *, death_label: str | None = None,
             survival_reward: str | None = None, initial=None, drop_death: bool = False,
             atol: float = ROW_SUM_ATOL, max_bytes: float | None = None) -> SurvivalModel:
    """A Storm DRN file (``.drn``), e.g. one written by :func:`~survival_em.formats.drn.to_drn`;
    its ``action`` names are the choice labels."""
    stormpy, source = import_stormpy(), str(path)
    if not Path(path).is_file():
        raise FormatError(f"`path` {source!r}: no such file")

    def labelled():
        parser = getattr(stormpy, "DirectEncodingParserOptions", None) or getattr(
            getattr(stormpy, "developer", None), "DirectEncodingParserOptions", None)
        if parser is None:  # pragma: no cover - an old stormpy: no choice labels
            return stormpy.build_model_from_drn(source)
        options = parser()
        options.build_choice_labeling = True
        return stormpy.build_model_from_drn(source, options=options)

    what, notes = "not a DRN file Storm can read", {}
    try:
        model = _storm_call(source, what, labelled)
    except FormatError as err:  # e.g. no `@nr_choices`, which Storm needs for choice labels only
        model = _storm_call(source, what, lambda: stormpy.build_model_from_drn(source))
        notes["choice_labels_unread"] = str(err)
    return from_storm_model(model, death_label=death_label, survival_reward=survival_reward,
                            initial=initial, drop_death=drop_death, source=source, atol=atol,
                            max_bytes=max_bytes, metadata=notes)
