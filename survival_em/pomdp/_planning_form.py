"""The planning form of a survival POMDP: lumped states and faces (private to the alpha planners).

Two exact reductions of proofs/Q9_alpha_vectors.md, computed once per model:

* **Lumping** (Q9 §5). States x, y with the same transition rows P(·|x,a) for every a and
  the same survival p(x,·) have the same entry in every alpha vector (each backup reads only
  those rows), so a belief enters the value only through its mass on each class. The classes
  are the planning states; G_{a,o}[u, u'] = Σ_{x' ∈ u'} P(x'|x_u, a) P(o|x') for any member
  x_u of u. A Cassandra ``.POMDP`` file read by :mod:`survival_em.formats.cassandra` has one
  state per (file state, last observation), with rows copied from the file's state: its pairs
  lump back to the file's states (hallway: 896 → 57, the file's 60 less three that share
  their rows), with no reliance on the labels.
* **Faces** (Q9 §6). After a step that emits o the belief lives on F_o = the planning states
  some (u, a) reaches with o; observations with the same F_o share one face.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.sparse as sp

from survival_em.core.model import SurvivalModel

__all__ = ["FORMS", "PlanningForm", "planning_form", "face_blocks"]


class PlanningForm(NamedTuple):
    """The model as the planner reads it (module docstring; Q9 §5–§6).

    n_states: the planning states (lumped classes of model states).
    state_of: ``(S,)`` the planning state of each model state.
    blocks: ``blocks[a][o]`` the CSR ``(n, n)`` matrix G_{a,o}[u, u'] =
        Σ_{x' ∈ u'} P(x'|x_u, a) P(o|x') (x_u any member of u).
    reward: ``(n, A)`` log p; survival: ``(n, A)`` p.
    faces: per face, the planning states it spans (ascending); face_of: ``(O,)`` the face of
        each observation (−1: o is never emitted after a step).
    """

    n_states: int
    state_of: np.ndarray
    blocks: tuple
    reward: np.ndarray
    survival: np.ndarray
    faces: tuple
    face_of: np.ndarray

    @property
    def n_actions(self) -> int:
        return self.reward.shape[1]


# -- the form --------------------------------------------------------------------------------


def _classes(model: SurvivalModel) -> np.ndarray:
    """Class of each state: equal transition rows (all actions) and equal survival (Q9 §5)."""
    p, n_a = model.transition_matrix, model.n_actions
    surv = np.asarray(model.survival, dtype=np.float64).reshape(model.n_states, -1)
    table: dict[bytes, int] = {}
    out = np.empty(model.n_states, dtype=np.int64)
    for x in range(model.n_states):
        lo, hi = p.indptr[x * n_a], p.indptr[(x + 1) * n_a]
        key = (np.diff(p.indptr[x * n_a:(x + 1) * n_a + 1]).tobytes() + p.indices[lo:hi].tobytes()
               + p.data[lo:hi].tobytes() + surv[x].tobytes())
        out[x] = table.setdefault(key, len(table))
    return out


#: The values of ``form``: lumped classes with faces, the model's own states with faces, or the
#: model's own states on one face spanning them all (vectors of length S: for measuring §5–§6).
FORMS = ("lumped", "model", "flat")


def planning_form(model: SurvivalModel, form: str = "lumped") -> PlanningForm:
    """The :class:`PlanningForm` of ``model`` in one of :data:`FORMS` (module docstring)."""
    if form not in FORMS:
        raise ValueError(f"`form` is {form!r}: expected one of {FORMS}")
    n_s, n_a = model.n_states, model.n_actions
    obs = sp.identity(n_s, format="csr") if model.observations is None else model.observations
    n_o = obs.shape[1]
    state_of = _classes(model) if form == "lumped" else np.arange(n_s, dtype=np.int64)
    n = int(state_of.max()) + 1
    rep = np.zeros(n, dtype=np.int64)
    rep[state_of[::-1]] = np.arange(n_s)[::-1]  # the first member of each class
    p = model.transition_matrix
    o_rows = np.repeat(np.arange(n_s), np.diff(obs.indptr))
    obs_coo = (o_rows, obs.indices.astype(np.int64), obs.data)
    blocks = []
    for a in range(n_a):
        rows = sp.csr_array(p[rep * n_a + a])  # (n, S): P(x'|x_u, a)
        r_u = np.repeat(np.arange(n), np.diff(rows.indptr))
        # (u, x') × (x', o) → (u, o, class(x'))
        pos = obs.indptr[rows.indices].astype(np.int64)
        cnt = np.diff(obs.indptr)[rows.indices]
        e = np.repeat(np.arange(rows.indices.size), cnt)
        k = pos[e] + (np.arange(e.size) - np.repeat(np.cumsum(cnt) - cnt, cnt))
        u, col, o = r_u[e], state_of[rows.indices[e]], obs_coo[1][k]
        val = rows.data[e] * obs_coo[2][k]
        per_o = []
        for oo in range(n_o):
            m = o == oo
            g = sp.csr_array((val[m], (u[m], col[m])), shape=(n, n))
            g.sum_duplicates()
            per_o.append(g)
        blocks.append(tuple(per_o))
    support = np.zeros((n_o, n), dtype=bool)
    for per_o in blocks:
        for oo, g in enumerate(per_o):
            support[oo, g.indices] = True
    faces, face_of, seen = [], np.full(n_o, -1, dtype=np.int64), {}
    if form == "flat":
        support[support.any(axis=1)] = True
    for oo in range(n_o):
        if support[oo].any():
            key = support[oo].tobytes()
            if key not in seen:
                seen[key] = len(faces)
                faces.append(np.flatnonzero(support[oo]))
            face_of[oo] = seen[key]
    return PlanningForm(n, state_of, tuple(blocks), np.asarray(model.reward)[rep],
                        np.asarray(model.survival, dtype=np.float64).reshape(n_s, -1)[rep]
                        * np.ones((1, n_a)), tuple(faces), face_of)


def face_blocks(form: PlanningForm) -> list:
    """``out[f][a]``: the (face of o, dense G_{a,o}[F_f, F_o], o) of the o that face f can emit
    under a, in ascending o."""
    out = []
    for face in form.faces:
        per_a = []
        for per_o in form.blocks:
            mats = []
            for o, g in enumerate(per_o):
                fo = int(form.face_of[o])
                m = g[face][:, form.faces[fo]].toarray() if fo >= 0 else None
                if m is not None and m.any():
                    mats.append((fo, m, o))
            per_a.append(mats)
        out.append(per_a)
    return out
