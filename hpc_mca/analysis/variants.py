"""The chart of a model comparison of one contact spot (``tools/friction_compare.py``),
drawn from its CSV (one row per run: variant, seed, mu, envelope peaks, cost).

    >>> from hpc_mca.analysis.variants import plot_variants
    >>> plot_variants("docs/friction_compare.csv").savefig("docs/friction_compare.png")
    ...                                                                    # doctest: +SKIP

Per variant (readable names, one row each): the friction coefficient of every realisation
(dots) and their mean ± its standard error (the scatter of the realisations / sqrt(n)),
the envelope peaks of the probe's v_x and v_y spectra (mean ± standard error), and the
cost: steps per second of one core, with the speed-up against the first variant.
"""
import csv
import math

import numpy as np

NAMES = {
    "mca_core": "automata bodies (reference)",
    "hybrid_N1": "hybrid, grid h = d",
    "hybrid_N2": "hybrid, grid h = 2d",
    "hybrid_N3": "hybrid, grid h = 3d",
    "hybrid_N3_band": "hybrid h = 3d + interface band",
    "all_mca": "all automata",
    "all_grid": "all grid",
}

__all__ = ["read_variants", "summarise_variants", "plot_variants", "NAMES"]


def read_variants(path):
    """Rows of the CSV as dicts of floats (text columns kept as text)."""
    rows = []
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            row = {}
            for k, v in r.items():
                try:
                    row[k] = float(v)
                except (TypeError, ValueError):
                    row[k] = v
            rows.append(row)
    return rows


def _mean_se(values):
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return math.nan, math.nan
    return float(v.mean()), (float(v.std(ddof=1) / math.sqrt(v.size)) if v.size > 1
                             else math.nan)


def summarise_variants(rows):
    """{variant: {"n", "mu", "mu_se", "mu_all", "env_vx", "env_vx_se", "env_vy",
    "env_vy_se", "steps_per_s"}} in the order the variants first appear."""
    out = {}
    for kind in dict.fromkeys(r["variant"] for r in rows):
        sel = [r for r in rows if r["variant"] == kind]
        mu, mu_se = _mean_se([r["mu"] for r in sel])
        ex, ex_se = _mean_se([r["envelope_vx_GHz"] for r in sel])
        ey, ey_se = _mean_se([r["envelope_vy_GHz"] for r in sel])
        out[kind] = {"n": len(sel), "mu": mu, "mu_se": mu_se,
                     "mu_all": [r["mu"] for r in sel], "env_vx": ex, "env_vx_se": ex_se,
                     "env_vy": ey, "env_vy_se": ey_se,
                     "steps_per_s": float(np.mean([r["steps"] / r["wall_s"] for r in sel]))}
    return out


def plot_variants(rows_or_path, title=None):
    """The comparison chart (Figure on the Agg canvas) from the CSV path or its rows."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from hpc_mca.analysis.units import plain_axis

    rows = read_variants(rows_or_path) if isinstance(rows_or_path, str) else rows_or_path
    summ = summarise_variants(rows)
    kinds = list(summ)
    labels = [f"{NAMES.get(k, k)}  (n = {summ[k]['n']})" for k in kinds]
    y = np.arange(len(kinds))[::-1]
    fig = Figure(figsize=(11.0, 1.6 + 0.55 * len(kinds)), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 4, sharey=True, gridspec_kw={"width_ratios": [1.5, 1, 1, 1]})
    colours = ["0.35", "tab:blue", "tab:green", "tab:purple", "tab:red", "tab:orange"]
    ref = summ[kinds[0]]
    ax = axes[0]
    for k, kind in enumerate(kinds):
        s = summ[kind]
        c = colours[k % len(colours)]
        ax.plot(s["mu_all"], np.full(len(s["mu_all"]), y[k]) + 0.18, ls="none", marker="o",
                ms=3.5, mfc="none", mec=c, alpha=0.8)
        ax.errorbar(s["mu"], y[k], xerr=s["mu_se"], fmt="s", color=c, ms=6, capsize=4)
        if k:
            d = s["mu"] / ref["mu"] - 1.0
            se = math.hypot(s["mu_se"] / ref["mu"], ref["mu_se"] * s["mu"] / ref["mu"] ** 2)
            ax.annotate(f"{d:+.1%} ± {se:.1%}", (s["mu"], y[k]), xytext=(0, -11),
                        textcoords="offset points", ha="center", fontsize=7, color=c)
    ax.axvline(ref["mu"], color="0.35", lw=0.6, ls=":")
    ax.set_xlabel("friction coefficient μ\n(circles: realisations; square: mean ± s.e.)")
    ax.set_yticks(y)
    ax.set_yticklabels(labels, fontsize=8.5)
    for ax, key, what in ((axes[1], "env_vx", "$v_x$"), (axes[2], "env_vy", "$v_y$")):
        for k, kind in enumerate(kinds):
            s = summ[kind]
            ax.errorbar(s[key], y[k], xerr=s[key + "_se"], fmt="s", ms=5, capsize=3,
                        color=colours[k % len(colours)])
        ax.axvline(ref[key], color="0.35", lw=0.6, ls=":")
        ax.set_xlabel(f"probe {what}: envelope\npeak (GHz), mean ± s.e.")
    ax = axes[3]
    for k, kind in enumerate(kinds):
        s = summ[kind]
        c = colours[k % len(colours)]
        ax.barh(y[k], s["steps_per_s"], height=0.5, color=c, alpha=0.8)
        ax.annotate(f"×{s['steps_per_s'] / ref['steps_per_s']:.1f}", (s["steps_per_s"], y[k]),
                    xytext=(3, 0), textcoords="offset points", va="center", fontsize=7.5)
    ax.set_xlabel("steps/s on one core\n(× the reference)")
    ax.set_xlim(0, 1.25 * max(s["steps_per_s"] for s in summ.values()))
    for ax in axes:
        ax.grid(True, axis="x", lw=0.3, alpha=0.5)
        plain_axis(ax, "x")
    ax.set_ylim(-0.7, len(kinds) - 0.3)
    fig.suptitle(title or "one contact spot modelled several ways (s.e.: standard error of "
                 "the mean over the realisations)", fontsize=9)
    return fig
