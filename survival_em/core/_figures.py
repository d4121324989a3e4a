"""Figure helpers shared by the verify and the Sarsa figures (matplotlib is imported by callers)."""

from __future__ import annotations

__all__ = ["legend_below"]


def legend_below(fig, axes, ncol: int = 2) -> None:
    """One legend for ``axes``, under the figure, so that it covers no data (labels once each)."""
    handles, labels = [], []
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    fig.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, 0.0), ncol=ncol,
               fontsize=8, frameon=False)
