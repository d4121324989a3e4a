"""Figures of a verification run (matplotlib, the ``plot`` extra), written atomically."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from survival_em.core._atomic import write_atomic

__all__ = ["plot_em_history", "plot_survival_curves"]


def _save_atomic(fig, path: Path) -> Path:
    return write_atomic(path, lambda tmp: fig.savefig(tmp, format="png", dpi=120,
                                                      bbox_inches="tight"))


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_em_history(histories: dict, vi_value: float, dp_log_survival: float,
                    path: str | os.PathLike) -> Path:
    """−F, T·J_T and log P(Ā_T) per iteration for each EM variant, with the VI optimum
    (max T·J_T) and the survival-DP optimum (max log P(Ā_T)) as lines."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    styles = {"soft-bellman": "-", "posterior": "--"}
    for name, history in histories.items():
        k = np.arange(1, len(history) + 1)
        ls = styles.get(name, ":")
        bound = ("−F after M-step" if name != "posterior"
                 else "−F at the E-step (tight: log P(Ā_T|π^(k−1)))")
        ax.plot(k, [r.neg_free_energy for r in history], ls, marker="o", ms=3,
                label=f"{name}: {bound}")
        ax.plot(k, [r.expected_log_reward for r in history], ls, marker="x", ms=4,
                label=f"{name}: T·J_T(π^k)")
        ax.plot(k, [r.log_survival for r in history], ls, marker="s", ms=3,
                label=f"{name}: log P(Ā_T|π^k)")
    ax.axhline(vi_value, color="k", lw=0.8, label="max T·J_T (value iteration)")
    ax.axhline(dp_log_survival, color="r", lw=0.8, label="max log P(Ā_T) (survival DP)")
    ax.set_xlabel("EM iteration k")
    ax.set_ylabel("nats")
    ax.legend(fontsize=7)
    ax.set_title("Algorithm 1: bound, RL objective and survival per iteration")
    try:
        return _save_atomic(fig, Path(path))
    finally:
        plt.close(fig)


def plot_survival_curves(curves: dict, path: str | os.PathLike) -> Path:
    """S(t) for each named policy (uniform, VI, survival DP, EM)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for name, curve in curves.items():
        ax.plot(np.arange(len(curve)), curve, label=name)
    ax.axhline(0.5, color="grey", lw=0.5, ls=":")
    ax.set_xlabel("t")
    ax.set_ylabel("S(t) = P(A₁ = … = A_t = 1)")
    ax.set_ylim(0, 1.02)
    ax.legend(fontsize=8)
    ax.set_title("Exact survival curves")
    try:
        return _save_atomic(fig, Path(path))
    finally:
        plt.close(fig)
