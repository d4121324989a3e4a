"""The backward scan's message, shared by the planners, the E-steps and the evaluators.

Every backward recursion of the package (value iteration, the survival DP, the policy's log βₜ,
the E-step's Vₜ or log βₜ and its record) carries a message xₜ over the states whose entries
grow like (T − t)·|r|. Each keeps it as z = xₜ − Mₜ with O(1) entries, Mₜ the sum of the
steps' shifts (each step's largest finite entry, 0 when none is finite) summed with Neumaier
compensation, so that 10⁵ steps add no drift (tests/mdp/test_vi_drift.py). One kernel call
makes the next shifted message from z; :class:`ShiftedMessage` does the rest, written once.
"""

from __future__ import annotations

import numpy as np

__all__ = ["CompensatedSum", "ShiftedMessage", "finite_max"]


class CompensatedSum:
    """Neumaier-compensated running sum (T up to 10⁵ terms without drift)."""

    __slots__ = ("total", "comp")

    def __init__(self) -> None:
        self.total = 0.0
        self.comp = 0.0

    def add(self, x: float) -> float:
        if x == -np.inf or self.total == -np.inf:  # log 0: absorbing, and no −inf − (−inf)
            self.total, self.comp = -np.inf, 0.0
            return -np.inf
        t = self.total + x
        if abs(self.total) >= abs(x):
            self.comp += (self.total - t) + x
        else:
            self.comp += (x - t) + self.total
        self.total = t
        return t + self.comp

    @property
    def value(self) -> float:
        return self.total + self.comp


def finite_max(x: np.ndarray) -> float:
    """The scalar a message is shifted by: its largest finite entry (0 if none, or if empty)."""
    top = float(np.max(x)) if x.size else 0.0
    return top if np.isfinite(top) else 0.0


class ShiftedMessage:
    """xₜ kept as ``z`` = xₜ − Mₜ (module docstring); starts at x_T = 0.

    ``take(v)``: the kernel's next message v = xₜ − Mₜ₊₁ (a fresh array, shifted in place);
    returns Mₜ. ``shift``: Mₜ so far; ``value()``: xₜ = z + Mₜ."""

    __slots__ = ("z", "_shift")

    def __init__(self, n_states: int) -> None:
        self.z = np.zeros(n_states)
        self._shift = CompensatedSum()

    @property
    def shift(self) -> float:
        return self._shift.value

    def take(self, v: np.ndarray) -> float:
        top = finite_max(v)
        v -= top
        self.z = v
        return self._shift.add(top)

    def value(self) -> np.ndarray:
        return self.z + self._shift.value
