"""A sweep's summary (``summary.json``) and figure (``figure.png``) from its rows.

Per group (a claim for ``claims``, the whole sweep for ``grid``, a checkpoint for ``sarsa``):

* ``counts``: rows per verdict;
* ``frequency[verdict]``: k / n with n the group's rows, and its 95% Clopper–Pearson interval
  (``scipy.stats.binomtest(k, n).proportion_ci(method="exact")``);
* ``values[column]``: over the rows that did not error and have a finite number: n, mean, the
  quantiles 0, 1, 5, 25, 50, 75, 95, 99, 100 % (``numpy.quantile``, linear), ``positive`` (how
  many are > 0), and 95% distribution-free intervals of the 50, 90 and 99 % quantiles
  (``scipy.stats.quantile_test(...).confidence_interval()``; NaN bounds where n is too small);
* for a claim that is a finding (C9, C11), ``values_of_findings``: the same over the rows with
  verdict ``finding`` only (the values above the tolerance, without the rounding-level ones).
"""

from __future__ import annotations

import math

import numpy as np

from survival_em.verify.claims import CLAIMS

__all__ = ["QUANTILES", "summarize", "write_figure"]

QUANTILES = (0.0, 0.01, 0.05, 0.25, 0.5, 0.75, 0.95, 0.99, 1.0)
CI_QUANTILES = (0.5, 0.9, 0.99)
CONFIDENCE = 0.95

#: The numeric columns summarised per kind (``claims``: value and residual).
VALUE_COLUMNS = {
    "claims": ("value", "residual"),
    "grid": ("uniform_median_lifetime", "vi_value", "vi_log_survival", "dp_log_survival", "gap",
             "battery_at_death_dp", "battery_at_death_vi", "peak_traced_mb"),
    "sarsa": ("median_lifetime", "mean_lifetime", "log_survival", "regret_log_survival",
              "regret_expected_log_reward", "battery_mean", "simulated_median_lifetime"),
}


def _finite(rows, column) -> np.ndarray:
    vals = [r.get(column) for r in rows if r.get("verdict") != "error"]
    return np.array([float(v) for v in vals
                     if isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)])


def value_summary(x: np.ndarray) -> dict:
    """n, mean, quantiles, positives and quantile intervals of ``x`` (module docstring)."""
    from scipy.stats import quantile_test

    if x.size == 0:
        return {"n": 0}
    out = {"n": int(x.size), "mean": float(x.mean()), "positive": int(np.count_nonzero(x > 0)),
           "quantiles": {f"{q:g}": float(v) for q, v in zip(QUANTILES, np.quantile(x, QUANTILES),
                                                            strict=True)}}
    intervals = {}
    for p in CI_QUANTILES:
        ci = quantile_test(x, q=float(np.quantile(x, p)), p=p).confidence_interval(CONFIDENCE)
        intervals[f"{p:g}"] = [float(ci.low), float(ci.high)]
    out["quantile_ci95"] = intervals
    return out


def group_summary(rows, columns) -> dict:
    from scipy.stats import binomtest

    n = len(rows)
    counts: dict[str, int] = {}
    for r in rows:
        counts[r["verdict"]] = counts.get(r["verdict"], 0) + 1
    freq = {}
    for verdict, k in sorted(counts.items()):
        ci = binomtest(k, n).proportion_ci(CONFIDENCE, method="exact")
        freq[verdict] = {"k": k, "n": n, "p": k / n, "ci95": [float(ci.low), float(ci.high)]}
    return {"rows": n, "counts": dict(sorted(counts.items())), "frequency": freq,
            "values": {c: value_summary(_finite(rows, c)) for c in columns}}


def _groups(spec, rows) -> dict[str, list]:
    if spec.kind == "claims":
        return {c: [r for r in rows if r["claim"] == c] for c in spec.config["claims"]}
    if spec.kind == "sarsa":
        eps = sorted({r["episodes"] for r in rows if r.get("episodes") is not None})
        out = {f"episodes={e}": [r for r in rows if r.get("episodes") == e] for e in eps}
        errors = [r for r in rows if r["verdict"] == "error"]
        if errors:
            out["errors"] = errors
        return out
    return {"all": list(rows)}


def summarize(spec, rows) -> dict:
    """The summary of a sweep's ``rows`` (module docstring), JSON-ready."""
    all_counts: dict[str, int] = {}
    for r in rows:
        all_counts[r["verdict"]] = all_counts.get(r["verdict"], 0) + 1
    groups = {g: group_summary(rs, VALUE_COLUMNS[spec.kind]) for g, rs in _groups(spec, rows).items()}
    if spec.kind == "claims":  # a finding's value apart from the rounding-level values below its tolerance
        for c, g in groups.items():
            found = [r for r in rows if r["claim"] == c and r["verdict"] == "finding"]
            if found:
                g["values_of_findings"] = value_summary(_finite(found, "value"))
    return {"kind": spec.kind, "config": spec.config, "rows": len(rows),
            "counts": dict(sorted(all_counts.items())), "confidence": CONFIDENCE, "groups": groups}


def _claims_figure(spec, rows, fig):
    claims = spec.config["claims"]
    ncols = min(3, len(claims))
    axes = fig.subplots(math.ceil(len(claims) / ncols), ncols, squeeze=False).ravel()
    for ax in axes[len(claims):]:
        ax.set_visible(False)
    for ax, c in zip(axes, claims, strict=False):
        x = _finite([r for r in rows if r["claim"] == c], "value")
        pos = x[x > 0]
        if pos.size:
            ax.hist(np.log10(pos), bins=40, color="tab:blue")
        if CLAIMS[c].finding:
            ax.axvline(np.log10(CLAIMS[c].tolerance), color="k", ls=":", lw=1,
                       label=f"tolerance {CLAIMS[c].tolerance:g}")
            ax.legend(fontsize=7)
        ax.set_xlabel("log10 value (nats)")
        ax.set_ylabel("models")
        ax.set_title(f"{c}: {pos.size} of {x.size} values > 0 (max {x.max() if x.size else 0:.3g})",
                     fontsize=9)
    fig.suptitle(f"{spec.config['models']}, T = {spec.config['horizon']}, "
                 f"K = {spec.config['iterations']}: the values > 0", fontsize=10)


def _grid_figure(spec, rows, fig):
    ok = [r for r in rows if r["verdict"] != "error"]
    cols = ("uniform_median_lifetime", "gap", "battery_at_death_dp")
    axes = fig.subplots(1, len(cols), squeeze=False)[0]
    varied = [k for k, v in spec.config["grid"].items() if len(v) > 1]  # the others are fixed
    labels = [",".join(f"{k}={r[k]}" for k in varied) or r["point"] for r in ok]
    for ax, col in zip(axes, cols, strict=True):
        vals = [np.nan if r.get(col) is None else float(r[col]) for r in ok]
        ax.barh(range(len(ok)), vals, color="tab:blue")
        ax.set_yticks(range(len(ok)), labels, fontsize=6)
        ax.set_title(col, fontsize=9)
    fixed = ", ".join(f"{k}={v[0]}" for k, v in spec.config["grid"].items() if len(v) == 1)
    fig.suptitle(f"paper_grid({fixed}), T = {spec.config['horizon']}", fontsize=9)


def _sarsa_figure(spec, rows, fig):
    ok = [r for r in rows if r["verdict"] != "error"]
    eps = sorted({r["episodes"] for r in ok})
    axes = fig.subplots(1, 2, squeeze=False)[0]
    for ax, col in zip(axes, ("median_lifetime", "log_survival"), strict=True):
        stats = []
        for e in eps:
            x = _finite([r for r in ok if r["episodes"] == e], col)
            stats.append(np.quantile(x, (0.0, 0.1, 0.5, 0.9, 1.0)) if x.size else np.full(5, np.nan))
        s = np.array(stats).reshape(len(eps), 5)
        ax.fill_between(eps, s[:, 0], s[:, 4], alpha=0.15, color="tab:blue", label="min–max")
        ax.fill_between(eps, s[:, 1], s[:, 3], alpha=0.35, color="tab:blue", label="10–90 %")
        ax.plot(eps, s[:, 2], color="tab:blue", label="median over seeds")
        if col == "median_lifetime" and ok and ok[0].get("optimum_median_lifetime") is not None:
            ax.axhline(ok[0]["optimum_median_lifetime"], color="k", ls="--", label="survival DP")
        ax.set_xlabel("training episodes")
        ax.set_title(f"exact {col} of the frozen policy", fontsize=9)
        ax.legend(fontsize=7)
    fig.suptitle(f"Sarsa(λ) over seeds {spec.config['seeds']}", fontsize=10)


def write_figure(spec, rows, path) -> None:
    """The value distributions (claims), the outputs per point (grid) or the band over seeds
    (sarsa), as a PNG at ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    cols, rows_ = {"grid": (3, max(1, len(rows) / 8)), "sarsa": (2, 1)}.get(spec.kind, (1, 1))
    if spec.kind == "claims":
        n = len(spec.config["claims"])
        cols, rows_ = min(3, n), math.ceil(n / 3)
    fig = Figure(figsize=(max(6.0, 4.2 * cols), 0.5 + 3.3 * rows_), layout="constrained")
    {"claims": _claims_figure, "grid": _grid_figure, "sarsa": _sarsa_figure}[spec.kind](spec, rows, fig)
    fig.savefig(path, dpi=110)
