"""Figures of a verification run (matplotlib, the ``plot`` extra), written atomically."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from survival_em.core.atomic import write_atomic
from survival_em.core.display import legend_below

__all__ = ["plot_em_history", "plot_survival_curves"]


def _save_atomic(fig, path: Path) -> Path:
    return write_atomic(path, lambda tmp: fig.savefig(tmp, format="png", dpi=120,
                                                      bbox_inches="tight"))


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _integer_ticks(ax) -> None:
    from matplotlib.ticker import MaxNLocator

    ax.xaxis.set_major_locator(MaxNLocator(integer=True))


def _legend_below(fig, axes, ncol: int = 2) -> None:
    legend_below(fig, axes, ncol)


def plot_em_history(histories: dict, vi_value: float, dp_log_survival: float,
                    path: str | os.PathLike) -> Path:
    """Per EM iteration k, for each variant: top, the bound −F and the RL objective T·J_T(π^k)
    with max T·J_T (value iteration); bottom, log P(Ā_T | π^k) with max log P(Ā_T) (the
    survival DP). Curves that coincide (−F = T·J_T after the soft-Bellman M-step, claim C4)
    are drawn as a wide pale line under a marked thin one, so both stay visible."""
    plt = _pyplot()
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(7, 6.4), sharex=True)
    colours = {"soft-bellman": "C0", "posterior": "C3"}
    for name, history in histories.items():
        k = np.arange(1, len(history) + 1)
        c = colours.get(name, "C2")
        bound = ("−F after the M-step" if name != "posterior"
                 else "−F at the E-step (= log P(Ā_T | π^(k−1)))")
        top.plot(k, [r.neg_free_energy for r in history], "-", color=c, lw=5, alpha=0.3,
                 label=f"{name}: {bound}")
        top.plot(k, [r.expected_log_reward for r in history], "--", color=c, lw=1.2,
                 marker="x", ms=6, label=f"{name}: T·J_T(π^k)")
        bottom.plot(k, [r.log_survival for r in history], "-", color=c, lw=1.2,
                    marker="o" if name != "posterior" else "s", ms=4,
                    label=f"{name}: log P(Ā_T | π^k)")
    top.axhline(vi_value, color="k", lw=1, ls=":", label="max T·J_T (value iteration)")
    bottom.axhline(dp_log_survival, color="k", lw=1, ls="-.",
                   label="max log P(Ā_T) (survival DP)")
    top.set_ylabel("T·J_T and −F (nats)")
    bottom.set_ylabel("log P(Ā_T) (nats)")
    bottom.set_xlabel("EM iteration k")
    for ax in (top, bottom):
        _integer_ticks(ax)
        ax.grid(alpha=0.3)
        ax.tick_params(labelbottom=True)
    top.set_title("Algorithm 1: bound, RL objective and survival per iteration")
    fig.tight_layout()
    _legend_below(fig, (top, bottom))
    try:
        return _save_atomic(fig, Path(path))
    finally:
        plt.close(fig)


_STYLES = [("-", None), ("--", "o"), (":", "s"), ("-.", "^"), ((0, (5, 1, 1, 1)), "v"),
           ((0, (1, 1)), "D")]


def plot_survival_curves(curves: dict, path: str | os.PathLike) -> Path:
    """S(t) for each named policy (uniform, VI, survival DP, EM): left on a linear scale with
    the labelled median line S = 1/2, right as log S(t). Each curve has its own line style
    and markers, so curves that coincide (VI and the survival DP often do) stay visible."""
    plt = _pyplot()
    fig, (lin, log) = plt.subplots(1, 2, figsize=(9, 4))
    for i, (name, curve) in enumerate(curves.items()):
        t = np.arange(len(curve))
        ls, marker = _STYLES[i % len(_STYLES)]
        every = max(1, len(curve) // 10)
        for ax, y in ((lin, curve), (log, curve)):
            ax.plot(t, y, linestyle=ls, marker=marker, markevery=(i % every, every), ms=5,
                    mfc="none", lw=1.4, color=f"C{i}", label=name)
    lin.axhline(0.5, color="grey", lw=0.8, ls=":", label="S(t) = 1/2 (median lifetime)")
    lin.set_ylim(0, 1.02)
    lin.set_ylabel("S(t) = P(A₁ = … = A_t = 1)")
    log.set_yscale("log")
    log.set_ylabel("S(t), log scale")
    for ax in (lin, log):
        ax.set_xlabel("t (steps)")
        _integer_ticks(ax)
        ax.grid(alpha=0.3)
    fig.suptitle("Exact survival curves")
    fig.tight_layout()
    _legend_below(fig, (lin, log), ncol=3)
    try:
        return _save_atomic(fig, Path(path))
    finally:
        plt.close(fig)
