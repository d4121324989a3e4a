"""The paper's grid world as an exact finite survival POMDP.

The source is the binding spec ``docs/paper-grid.md``, which fixes every
choice the experiment section of the paper leaves open; this module builds
that model and nothing else.  The step, from ``s = (x, a, b, E, c)`` under
action ``u`` (n = width·height cells, β = ``b_drift``):

1. action: a move gives ``x' = neighbour(x, u)`` (``x`` at a wall) and
   ``(a', b', c') = (a, b, 1)``; EAT on A gives ``x' = x``, ``c' = 2``,
   ``a' ~ U(cells ∖ {a, b})``, ``b' = b``; EAT on B gives ``x' = x``, ``c' = 3``,
   ``b' ~ U(cells ∖ {a, b})``, ``a' = a``; EAT elsewhere gives
   ``(x', a', b', c') = (x, a, b, 1)``;
2. drift of B: ``b'' = b'`` w.p. 1 − β, else ``b'' ~ U(cells ∖ {a', b'})``;
3. battery: ``E' = min(E_max, max(0, E − decay + recharge·[A eaten]))``.

Survival is ``p(s) = f(E)·g(c)`` with ``f(E) = exp(−(E − optimum)² / scale)``
and ``g(c) = poison_factor`` if ``c = 3`` else 1; the observation is the
deterministic ``o = (x, a, b, c, Ê)``, ``Ê = min(bins − 1, ⌊E·bins / E_max⌋)``.

Encodings (fixed here, used by every other module)
--------------------------------------------------
=================  ==================================================================
cell               ``i = row·width + col``, row 0 at the top, col 0 at the left
pair ``(a, b)``    ``pair = a·(n − 1) + b − [b > a]``, ``0 ≤ pair < n(n − 1)``
state              ``s = (((x·n_pairs + pair)·(E_max + 1) + E)·3 + (c − 1))``
observation        ``o = ((x·n_pairs + pair)·3 + (c − 1))·bins + Ê``
action             0 UP, 1 DOWN, 2 RIGHT, 3 LEFT, 4 EAT
=================  ==================================================================

:class:`GridLayout` encodes and decodes both indices; ``paper_grid().state_labels``
and ``.observation_labels`` are the decoded structured arrays.
"""

from __future__ import annotations

import math
from numbers import Integral, Real
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp

from survival_em.core.errors import ModelError
from survival_em.core.model import SurvivalModel

__all__ = [
    "ACTION_LABELS",
    "DECAY_READINGS",
    "POISON_READINGS",
    "UP",
    "DOWN",
    "RIGHT",
    "LEFT",
    "EAT",
    "GridLayout",
    "OBSERVATION_DTYPE",
    "STATE_DTYPE",
    "paper_grid",
]

UP, DOWN, RIGHT, LEFT, EAT = range(5)
#: The readings of "decreases by 1%" (``decay_reading``): ``"units"`` (the spec's: ``decay``
#: battery units per step) or ``"percent"`` (``decay`` % of the current level, rounded to the
#: nearest unit, halves up: ``⌊(decay·E + 50) / 100⌋``).
DECAY_READINGS = ("units", "percent")
#: The readings of the poison flag C (``poison_reading``): ``"one-step"`` (the spec's: C = 1
#: only right after B was eaten) or ``"sticky"`` (C stays 1 for the rest of the episode: c = 3
#: is kept on every later step, so the observed c stays 3 as well).
POISON_READINGS = ("one-step", "sticky")
#: Action names, in action-index order (spec, "Cells and actions").
ACTION_LABELS = ("UP", "DOWN", "RIGHT", "LEFT", "EAT")
_N_ACTIONS = len(ACTION_LABELS)
_N_C = 3  # c ∈ {1 nothing, 2 A, 3 B}

#: Fields of ``state_labels`` (c ∈ {1, 2, 3} as in the spec).
STATE_DTYPE = np.dtype([("x", np.int32), ("a", np.int32), ("b", np.int32),
                        ("E", np.int32), ("c", np.int32)])
#: Fields of ``observation_labels``.
OBSERVATION_DTYPE = np.dtype([("x", np.int32), ("a", np.int32), ("b", np.int32),
                              ("c", np.int32), ("E_hat", np.int32)])


def _as_int_array(name: str, values, low: int, high: int) -> np.ndarray:
    """``values`` as an int64 array, each in ``low .. high`` (else ModelError)."""
    arr = np.asarray(values)
    if arr.size and (arr.dtype == bool or not np.issubdtype(arr.dtype, np.integer)):
        raise ModelError(f"`{name}` has dtype {arr.dtype}: expected integers")
    arr = arr.astype(np.int64)
    bad = (arr < low) | (arr > high)
    if bad.any():
        k = np.unravel_index(int(np.flatnonzero(bad.ravel())[0]), arr.shape)
        where = f"[{', '.join(map(str, k))}]" if arr.ndim else ""
        raise ModelError(f"`{name}{where}` is {int(arr[k])}: expected {low} .. {high}")
    return arr


class GridLayout(NamedTuple):
    """Index encodings of the grid's states and observations (module docstring).

    width, height: the grid; n = width·height cells.
    battery_max: E_max; the battery takes the values 0 .. E_max.
    battery_bins: the number of observed battery classes Ê ∈ 0 .. bins − 1.
    """

    width: int = 3
    height: int = 3
    battery_max: int = 100
    battery_bins: int = 20

    @classmethod
    def of(cls, model: SurvivalModel) -> GridLayout:
        """The layout of a model built by :func:`paper_grid` (read from its metadata)."""
        meta = model.metadata
        if meta.get("builder") != "paper_grid":
            raise ModelError("`model` was not built by paper_grid: its metadata has no layout")
        return cls(*(int(meta["params"][k]) for k in cls._fields))

    @property
    def n_cells(self) -> int:
        return self.width * self.height

    @property
    def n_pairs(self) -> int:
        """Ordered pairs (a, b) of distinct cells: n(n − 1)."""
        return self.n_cells * (self.n_cells - 1)

    @property
    def n_battery(self) -> int:
        return self.battery_max + 1

    @property
    def n_states(self) -> int:
        return self.n_cells * self.n_pairs * self.n_battery * _N_C

    @property
    def n_observations(self) -> int:
        return self.n_cells * self.n_pairs * _N_C * self.battery_bins

    # -- cells and pairs ----------------------------------------------------------------
    def pair_index(self, a, b) -> np.ndarray:
        """``pair = a·(n − 1) + b − [b > a]`` for distinct cells ``a != b``."""
        n = self.n_cells
        a = _as_int_array("a", a, 0, n - 1)
        b = _as_int_array("b", b, 0, n - 1)
        same = np.broadcast_to(a == b, np.broadcast_shapes(a.shape, b.shape))
        if same.any():
            k = np.unravel_index(int(np.flatnonzero(same.ravel())[0]), same.shape)
            where = f"[{', '.join(map(str, k))}]" if same.ndim else ""
            raise ModelError(f"`a{where}` equals `b{where}`: the objects never share a cell")
        return a * (n - 1) + b - (b > a)

    def pair_cells(self, pair) -> tuple[np.ndarray, np.ndarray]:
        """Inverse of :meth:`pair_index`: the cells ``(a, b)`` of each pair index."""
        pair = _as_int_array("pair", pair, 0, self.n_pairs - 1)
        a, j = np.divmod(pair, self.n_cells - 1)
        return a, j + (j >= a)

    def neighbour(self, x, u) -> np.ndarray:
        """The agent's cell after action ``u`` from cell ``x`` (``x`` at a wall or on EAT)."""
        x = _as_int_array("x", x, 0, self.n_cells - 1)
        u = _as_int_array("u", u, 0, _N_ACTIONS - 1)
        row, col = np.divmod(x, self.width)
        row = row + (u == DOWN) * (row < self.height - 1) - (u == UP) * (row > 0)
        col = col + (u == RIGHT) * (col < self.width - 1) - (u == LEFT) * (col > 0)
        return row * self.width + col

    # -- states -------------------------------------------------------------------------
    def state_index(self, x, a, b, E, c) -> np.ndarray:
        """``s = (((x·n_pairs + pair)·(E_max + 1) + E)·3 + (c − 1))``, vectorised; c ∈ 1..3."""
        x = _as_int_array("x", x, 0, self.n_cells - 1)
        pair = self.pair_index(a, b)
        E = _as_int_array("E", E, 0, self.battery_max)
        c = _as_int_array("c", c, 1, _N_C)
        return ((x * self.n_pairs + pair) * self.n_battery + E) * _N_C + (c - 1)

    def decode_state(self, s) -> np.ndarray:
        """Structured array with fields ``x, a, b, E, c`` of each state index."""
        s = _as_int_array("s", s, 0, self.n_states - 1)
        rest, c0 = np.divmod(s, _N_C)
        rest, E = np.divmod(rest, self.n_battery)
        x, pair = np.divmod(rest, self.n_pairs)
        a, b = self.pair_cells(pair)
        out = np.empty(s.shape, dtype=STATE_DTYPE)
        out["x"], out["a"], out["b"], out["E"], out["c"] = x, a, b, E, c0 + 1
        return out

    # -- observations -------------------------------------------------------------------
    def battery_class(self, E) -> np.ndarray:
        """``Ê = min(bins − 1, ⌊E·bins / E_max⌋)``, in exact integer arithmetic."""
        E = _as_int_array("E", E, 0, self.battery_max)
        return np.minimum(self.battery_bins - 1, (E * self.battery_bins) // self.battery_max)

    def observation_index(self, x, a, b, c, E_hat) -> np.ndarray:
        """``o = ((x·n_pairs + pair)·3 + (c − 1))·bins + Ê``, vectorised; c ∈ 1..3."""
        x = _as_int_array("x", x, 0, self.n_cells - 1)
        pair = self.pair_index(a, b)
        c = _as_int_array("c", c, 1, _N_C)
        E_hat = _as_int_array("E_hat", E_hat, 0, self.battery_bins - 1)
        return ((x * self.n_pairs + pair) * _N_C + (c - 1)) * self.battery_bins + E_hat

    def decode_observation(self, o) -> np.ndarray:
        """Structured array with fields ``x, a, b, c, E_hat`` of each observation index."""
        o = _as_int_array("o", o, 0, self.n_observations - 1)
        rest, E_hat = np.divmod(o, self.battery_bins)
        rest, c0 = np.divmod(rest, _N_C)
        x, pair = np.divmod(rest, self.n_pairs)
        a, b = self.pair_cells(pair)
        out = np.empty(o.shape, dtype=OBSERVATION_DTYPE)
        out["x"], out["a"], out["b"], out["c"], out["E_hat"] = x, a, b, c0 + 1, E_hat
        return out

    def observation_of_state(self, s) -> np.ndarray:
        """The observation index ``o(s)`` of each state index (deterministic)."""
        st = self.decode_state(s)
        return self.observation_index(st["x"], st["a"], st["b"], st["c"],
                                      self.battery_class(st["E"]))


# -- parameter validation ---------------------------------------------------------------
def _int_param(name: str, value, low: int, high: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, Integral):
        raise ModelError(f"`{name}` is {value!r}: expected an integer")
    value = int(value)
    if value < low or (high is not None and value > high):
        bound = f">= {low}" if high is None else f"in {low} .. {high}"
        raise ModelError(f"`{name}` is {value}: expected an integer {bound}")
    return value


def _real_param(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, Real) or not math.isfinite(value):
        raise ModelError(f"`{name}` is {value!r}: expected a finite real number")
    return float(value)


def _validated_params(**p) -> dict:
    out = {
        "width": _int_param("width", p["width"], 1),
        "height": _int_param("height", p["height"], 1),
        "battery_max": _int_param("battery_max", p["battery_max"], 1),
    }
    n = out["width"] * out["height"]
    if n < 3:
        raise ModelError(
            f"`width` * `height` is {out['width']} * {out['height']} = {n}: need >= 3 cells, "
            "since EAT moves an object to one of width*height - 2 other cells"
        )
    out["battery_start"] = _int_param("battery_start", p["battery_start"], 0, out["battery_max"])
    out["decay"] = _int_param("decay", p["decay"], 0)
    out["recharge"] = _int_param("recharge", p["recharge"], 0)
    out["optimum"] = _real_param("optimum", p["optimum"])
    out["scale"] = _real_param("scale", p["scale"])
    if out["scale"] <= 0:
        raise ModelError(f"`scale` is {p['scale']!r}: expected > 0")
    out["poison_factor"] = _real_param("poison_factor", p["poison_factor"])
    if not 0 < out["poison_factor"] <= 1:
        raise ModelError(f"`poison_factor` is {p['poison_factor']!r}: expected in (0, 1]")
    out["b_drift"] = _real_param("b_drift", p["b_drift"])
    if not 0 <= out["b_drift"] <= 1:
        raise ModelError(f"`b_drift` is {p['b_drift']!r}: expected in [0, 1]")
    out["battery_bins"] = _int_param("battery_bins", p["battery_bins"], 1)
    for name, allowed in (("decay_reading", DECAY_READINGS), ("poison_reading", POISON_READINGS)):
        if p[name] not in allowed:
            raise ModelError(f"`{name}` is {p[name]!r}: expected one of {', '.join(allowed)}")
        out[name] = p[name]
    # Keep the caller's int-vs-float spelling of the real parameters in the metadata.
    for k in ("optimum", "scale", "poison_factor", "b_drift"):
        if isinstance(p[k], Integral):
            out[k] = int(p[k])
    return out


# -- the build --------------------------------------------------------------------------
class _StepTable(NamedTuple):
    """The step on the (x, a, b) part only, for every base ``k = (x·n_pairs + pair)·A + u``.

    base: base index k of each entry, sorted, then ``succ`` ascending within k.
    succ: successor ``x'·n_pairs + pair(a', b'')`` of each entry.
    prob: P(x', a', b'' | x, a, b, u) of each entry (duplicates summed, zeros dropped).
    ate_a: per base, whether A is eaten (then E gains ``recharge``).
    c_next: per base, c' ∈ {1, 2, 3}.
    """

    base: np.ndarray
    succ: np.ndarray
    prob: np.ndarray
    ate_a: np.ndarray
    c_next: np.ndarray


def _others(layout: GridLayout) -> np.ndarray:
    """``others[pair]``: the n − 2 cells other than a and b, ascending, shape (n_pairs, n − 2)."""
    n = layout.n_cells
    a, b = layout.pair_cells(np.arange(layout.n_pairs))
    cells = np.arange(n)
    keep = (cells != a[:, None]) & (cells != b[:, None])
    return np.broadcast_to(cells, keep.shape)[keep].reshape(layout.n_pairs, n - 2)


def _step_table(layout: GridLayout, b_drift: float) -> _StepTable:
    """Steps 1 and 2 of the spec's step, vectorised over every (x, a, b, u)."""
    n, n_pairs, n_act = layout.n_cells, layout.n_pairs, _N_ACTIONS
    others = _others(layout)
    x, pair, u = (g.ravel() for g in np.meshgrid(
        np.arange(n), np.arange(n_pairs), np.arange(n_act), indexing="ij"))
    base = (x * n_pairs + pair) * n_act + u
    a, b = layout.pair_cells(pair)
    ate_a = (u == EAT) & (x == a)
    ate_b = (u == EAT) & (x == b)
    plain = ~(ate_a | ate_b)
    # Step 1, one row per outcome: (base, x', a', b', P(step 1)).
    m = n - 2
    k_a, k_b = np.flatnonzero(ate_a), np.flatnonzero(ate_b)
    s1_base = np.concatenate([base[plain], np.repeat(base[k_a], m), np.repeat(base[k_b], m)])
    s1_x = np.concatenate([layout.neighbour(x[plain], u[plain]),
                           np.repeat(x[k_a], m), np.repeat(x[k_b], m)])
    s1_a = np.concatenate([a[plain], others[pair[k_a]].ravel(), np.repeat(a[k_b], m)])
    s1_b = np.concatenate([b[plain], np.repeat(b[k_a], m), others[pair[k_b]].ravel()])
    s1_p = np.concatenate([np.ones(plain.sum()), np.full((k_a.size + k_b.size) * m, 1.0 / m)])
    # Step 2, drift of B: b'' = b' w.p. 1 − β, else each of the n − 2 others w.p. β/(n − 2).
    s1_pair = layout.pair_index(s1_a, s1_b)
    b2 = np.concatenate([s1_b[:, None], others[s1_pair]], axis=1)
    p2 = np.concatenate([[1.0 - b_drift], np.full(m, b_drift / m)])
    succ = s1_x[:, None] * n_pairs + layout.pair_index(s1_a[:, None], b2)
    prob = s1_p[:, None] * p2[None, :]
    base_e = np.broadcast_to(s1_base[:, None], succ.shape).ravel()
    succ, prob = succ.ravel(), prob.ravel()
    nonzero = prob > 0
    base_e, succ, prob = base_e[nonzero], succ[nonzero], prob[nonzero]
    # Sum duplicates (EAT on B: b'' is reached through several b'), sorted by (base, succ).
    order = np.lexsort((succ, base_e))
    base_e, succ, prob = base_e[order], succ[order], prob[order]
    key = base_e * (n * n_pairs) + succ
    first = np.flatnonzero(np.concatenate([[True], key[1:] != key[:-1]]))
    c_next = np.where(ate_a, 2, np.where(ate_b, 3, 1))
    # meshgrid(indexing="ij") over (x, pair, u) makes base == arange(K): per-base arrays
    # are indexed by base directly.
    return _StepTable(base_e[first], succ[first], np.add.reduceat(prob, first), ate_a, c_next)


#: Non-zeros filled per chunk of the stacked build (its temporaries are a few arrays this long).
_CHUNK_NNZ = 1 << 20


def _stacked_matrix(layout: GridLayout, table: _StepTable, e_next: np.ndarray,
                    sticky: bool = False) -> sp.csr_array:
    """P(s' | s, u) as the canonical stacked ``(S·A, S)`` CSR (row ``s·A + u``), written in
    place chunk by chunk from the step table (broadcast over E and c; with ``sticky``, a row
    with c = 3 keeps c' = 3): the only arrays of the matrix's length are the matrix's own.

    Row ``s·A + u`` holds the entries of base ``k = xp·A + u``, ``xp = s // ((E_max + 1)·3)``,
    in the table's order (successors ascending); E and c shift every column of a row alike
    (``col = (succ·(E_max + 1) + E')·3 + c' − 1``), so the columns stay sorted and distinct.
    """
    n_bat, n_s, n_a = layout.n_battery, layout.n_states, _N_ACTIONS
    per_xp = n_bat * _N_C  # states per (x, pair)
    n_base = layout.n_cells * layout.n_pairs * n_a
    counts = np.bincount(table.base, minlength=n_base)
    base_start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    # row r = s·A + u has base (s // per_xp)·A + u
    rows_per_xp = per_xp * n_a
    row_base = (np.arange(n_s * n_a) // rows_per_xp) * n_a + np.arange(n_s * n_a) % n_a
    row_len = counts[row_base]
    nnz = int(row_len.sum())
    # int64 row pointers (and so indices: scipy keeps one index dtype) once nnz passes 2³¹ − 1
    index_dtype = np.int32 if max(nnz, n_s * n_a) < np.iinfo(np.int32).max else np.int64
    indptr = np.zeros(n_s * n_a + 1, dtype=index_dtype)
    np.cumsum(row_len, out=indptr[1:])
    del row_len
    data = np.empty(nnz)
    indices = np.empty(nnz, dtype=index_dtype)  # scipy keeps one index dtype for both
    rows_per_chunk = max(1, int(_CHUNK_NNZ // max(1, counts.max(initial=1))))
    for r0 in range(0, n_s * n_a, rows_per_chunk):
        r1 = min(n_s * n_a, r0 + rows_per_chunk)
        k0, k1 = int(indptr[r0]), int(indptr[r1])
        lengths = np.diff(indptr[r0:r1 + 1]).astype(np.int64)
        row = np.repeat(np.arange(r0, r1), lengths)
        base = row_base[row]
        entry = base_start[base] + (np.arange(k0, k1) - indptr[row])
        state = row // n_a
        e_col = e_next[table.ate_a[base].astype(np.intp), (state // _N_C) % n_bat]
        c_col = table.c_next[base]
        if sticky:  # the poison flag stays set: c = 3 stays 3 (row s has c − 1 = s mod 3)
            c_col = np.where(state % _N_C == _N_C - 1, _N_C, c_col)
        data[k0:k1] = table.prob[entry]
        indices[k0:k1] = (table.succ[entry] * n_bat + e_col) * _N_C + (c_col - 1)
    return sp.csr_array((data, indices, indptr), shape=(n_s * n_a, n_s))


def paper_grid(
    *,
    width: int = 3,
    height: int = 3,
    battery_max: int = 100,
    battery_start: int = 60,
    decay: int = 1,
    recharge: int = 5,
    optimum: float = 60,
    scale: float = 1000,
    poison_factor: float = 0.5,
    b_drift: float = 0.01,
    battery_bins: int = 20,
    decay_reading: str = "units",
    poison_reading: str = "one-step",
) -> SurvivalModel:
    """The paper's grid world, exactly as ``docs/paper-grid.md`` defines it.

    Parameters
    ----------
    width, height : int
        Grid size; ``width * height >= 3`` (EAT moves an object to one of the
        n − 2 other cells).
    battery_max : int
        E_max ≥ 1; the battery E takes the integer values 0 .. E_max.
    battery_start : int
        E at the start of an episode, in 0 .. E_max.
    decay, recharge : int
        E lost on every step, and gained when A is eaten; both ≥ 0.
    optimum, scale : float
        ``f(E) = exp(−(E − optimum)² / scale)``, ``scale > 0``.
    poison_factor : float
        ``g(c) = poison_factor`` if ``c = 3`` (B eaten), else 1; in (0, 1].
    b_drift : float
        β ∈ [0, 1], the probability that B jumps on a step.
    battery_bins : int
        Number of observed battery classes, ≥ 1.  With more bins than battery
        levels some observation indices are never emitted.
    decay_reading : {"units", "percent"}
        How "decreases by 1%" is read (``docs/paper-grid.md``, "Readings"): ``"units"``
        (default, the spec) loses ``decay`` units per step; ``"percent"`` loses
        ``⌊(decay·E + 50) / 100⌋`` units, ``decay`` % of the current level to the nearest unit.
    poison_reading : {"one-step", "sticky"}
        ``"one-step"`` (default, the spec): g = ``poison_factor`` on the step after B was eaten
        only; ``"sticky"``: once B is eaten c stays 3 (and g = ``poison_factor``) for the rest of
        the episode.

    Returns
    -------
    SurvivalModel
        S = n·n(n − 1)·(E_max + 1)·3 states, 5 actions, O = n·n(n − 1)·3·bins
        observations (196,344, 5 and 38,880 with the defaults), encoded as in
        the module docstring (:class:`GridLayout`).  ``survival[s] = f(E)·g(c)``;
        ``initial`` is uniform over the n·n(n − 1) states with
        ``E = battery_start, c = 1``; ``observations`` is the one-hot (S, O)
        matrix of ``o(s) = (x, a, b, c, Ê)``; ``metadata["params"]`` holds every
        keyword.

    Raises
    ------
    ModelError
        Naming the parameter and its value, when it is out of range, or when
        ``f`` underflows to 0 on some battery level (survival must be > 0).

    Notes
    -----
    One step from ``s = (x, a, b, E, c)`` under ``u``, with n cells, β = b_drift
    and ``O(a, b) = cells ∖ {a, b}`` (|O| = n − 2):

    * move u: ``x' = neighbour(x, u)``, ``c' = 1``, ``a' = a``,
      ``b'' = b`` w.p. 1 − β and each ``b'' ∈ O(a, b)`` w.p. β/(n − 2);
    * EAT, x = a: ``x' = x``, ``c' = 2``, ``P(a', b = b'') = (1 − β)/(n − 2)``
      and ``P(a', b'') = β/(n − 2)²`` for ``a' ∈ O(a, b)``, ``b'' ∈ O(a', b)``;
    * EAT, x = b: ``x' = x``, ``c' = 3``, ``a' = a``,
      ``P(b'') = (1 − β)/(n − 2) + (n − 3)β/(n − 2)²`` for ``b'' ∈ O(a, b)`` and
      ``P(b'' = b) = β/(n − 2)`` (B jumps away and drifts back);
    * EAT elsewhere: as a move that stays at ``x``;
    * always ``E' = min(E_max, max(0, E − decay + recharge·[c' = 2]))`` (with
      ``decay_reading="percent"`` the loss is ``⌊(decay·E + 50) / 100⌋`` instead of ``decay``);
    * with ``poison_reading="sticky"``, c' = 3 whenever c = 3.

    Notation: the paper's poison flag is ``C = 1`` exactly when ``c = 3``, so
    ``g(C) = poison_factor·[C = 1] + [C = 0]``; its "decreases by 1%" is
    ``decay = 1`` battery unit per step, as the spec fixes it.

    The (x, a, b) part of a step depends only on (x, a, b, u) and E' only on E
    and whether A was eaten, so the build tabulates steps 1 and 2 once per
    (x, a, b, u) and broadcasts over E and c (the next state does not depend on
    c, except that c = 3 is kept under the sticky reading); it needs no loop over states.

    References
    ----------
    ``docs/paper-grid.md``; the paper's "Experiment" section.
    """
    params = _validated_params(
        width=width, height=height, battery_max=battery_max, battery_start=battery_start,
        decay=decay, recharge=recharge, optimum=optimum, scale=scale,
        poison_factor=poison_factor, b_drift=b_drift, battery_bins=battery_bins,
        decay_reading=decay_reading, poison_reading=poison_reading)
    layout = GridLayout(params["width"], params["height"], params["battery_max"],
                        params["battery_bins"])
    energies = np.arange(layout.n_battery)
    f = np.exp(-((energies - float(params["optimum"])) ** 2) / float(params["scale"]))
    if not (f > 0).all():
        e0 = int(energies[np.flatnonzero(f <= 0)[0]])
        raise ModelError(
            f"`scale` is {params['scale']!r}: f(E) = exp(-(E - optimum)^2 / scale) underflows "
            f"to 0 at E = {e0} (optimum {params['optimum']!r}); survival must be > 0"
        )
    index_dtype = np.int32 if layout.n_states < np.iinfo(np.int32).max else np.int64
    table = _step_table(layout, float(params["b_drift"]))
    gain = np.array([[0], [params["recharge"]]])
    if params["decay_reading"] == "units":
        loss = np.full(layout.n_battery, params["decay"])
    else:  # decay % of E, to the nearest unit (halves up), in exact integer arithmetic
        loss = (params["decay"] * energies + 50) // 100
    e_next = np.clip(energies[None, :] - loss[None, :] + gain, 0, layout.battery_max)
    sticky = params["poison_reading"] == "sticky"
    transitions = _stacked_matrix(layout, table, e_next, sticky)
    g = np.array([1.0, 1.0, float(params["poison_factor"])])
    survival = np.tile((f[:, None] * g[None, :]).ravel(), layout.n_cells * layout.n_pairs)
    n_xp = layout.n_cells * layout.n_pairs
    starts = (np.arange(n_xp) * layout.n_battery + params["battery_start"]) * _N_C
    initial = np.zeros(layout.n_states)
    initial[starts] = 1.0 / n_xp
    states = np.arange(layout.n_states)
    obs = sp.csr_array(
        (np.ones(layout.n_states), layout.observation_of_state(states).astype(index_dtype),
         np.arange(layout.n_states + 1, dtype=index_dtype)),
        shape=(layout.n_states, layout.n_observations))
    return SurvivalModel(
        transitions, survival, initial, obs,
        state_labels=layout.decode_state(states),
        action_labels=list(ACTION_LABELS),
        observation_labels=layout.decode_observation(np.arange(layout.n_observations)),
        metadata={"name": "paper-grid", "builder": "paper_grid", "params": params},
        copy=False,  # the stacked matrix was built for the model: adopted, not copied
    )
