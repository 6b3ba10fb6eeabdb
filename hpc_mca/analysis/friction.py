"""Friction records of a contact-spot run: statistics and a time plot.

A friction run (docs/theory.md#the-friction-contact-spot) adds time series (dimension ``time`` only) to sensors.nc:

* ``friction_force`` (N/m): tangential force through the contact layer on the upper block,
  per metre of thickness; ``normal_force`` (N/m);
* ``friction_coefficient`` (1) = friction_force / normal_force;
* ``qfl_thickness`` (m): thickness of the quasi-fluid layer, NaN where not computed.

    >>> from hpc_mca.analysis import open_run
    >>> from hpc_mca.analysis.friction import friction_statistics, plot_friction
    >>> run = open_run("output/friction")                               # doctest: +SKIP
    >>> friction_statistics(run.sensors)["mu_mean"]                     # doctest: +SKIP
    >>> plot_friction(run.sensors).savefig("friction.png")              # doctest: +SKIP
"""
import math

import numpy as np

FRICTION_VARIABLES = ("friction_force", "normal_force", "friction_coefficient",
                      "qfl_thickness")

__all__ = ["FRICTION_VARIABLES", "has_friction", "friction_statistics", "batch_means_stderr",
           "sliding_distance", "plot_friction"]


def has_friction(ds):
    """Whether the dataset holds the friction coefficient or both forces."""
    return ds is not None and ("friction_coefficient" in ds
                               or ("friction_force" in ds and "normal_force" in ds))


def _time(ds):
    from hpc_mca.analysis.spectra import _seconds

    return _seconds(ds["time"].values)


def _coefficient(ds):
    if "friction_coefficient" in ds:
        return np.asarray(ds["friction_coefficient"].values, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return (np.asarray(ds["friction_force"].values, dtype=float)
                / np.asarray(ds["normal_force"].values, dtype=float))


def _job_text(ds, job):
    if job is not None:
        return job if isinstance(job, str) else getattr(job, "text", getattr(job, "job_text",
                                                                            None))
    return ds.attrs.get("job_text") if ds is not None else None


def sliding_distance(job, t_end, t_start=0.0):
    """Distance (m) the top boundary slides between ``t_start`` and ``t_end`` (s): the
    integral of its ``vx`` history (ramp included); NaN when the job has no top ``vx``."""
    from hpc_mca.analysis.jobinfo import history_function, job_parameters
    from hpc_mca.config import JobError

    try:
        h = job_parameters(job)["vx_history"]
    except (JobError, TypeError):
        return float("nan")
    if h is None or not (np.isfinite(t_end) and t_end > t_start):
        return float("nan")
    v = history_function(h)
    ts = np.linspace(t_start, t_end, 4001)
    vs = np.array([v(float(x)) for x in ts])
    trapz = getattr(np, "trapezoid", None) or np.trapz     # numpy < 2 has only trapz
    return float(trapz(vs, ts))


def _stats(x):
    x = x[np.isfinite(x)]
    if x.size == 0:
        return (math.nan,) * 4
    return float(x.mean()), float(x.std()), float(x.min()), float(x.max())


def batch_means_stderr(t, ft, fn, period=None, min_batches=4):
    """Standard error of mu = mean(ft)/mean(fn) by batch means, and the batch count.

    The friction force of a rough contact is modulated at the roughness period lambda_r/V
    and rings at the stack's eigenfrequencies, so samples are strongly correlated; batches
    of whole periods (``period``, s) remove the modulation from the batch-to-batch scatter.
    The batch length is the smallest multiple of ``period`` that gives at most 20 batches
    (without a period: 10 equal batches). (NaN, n) if fewer than ``min_batches`` fit.
    """
    t = np.asarray(t, dtype=float)
    # each sample stands for one sampling interval: n samples cover n intervals
    span = (t[-1] - t[0]) * t.size / (t.size - 1) if t.size > 1 else 0.0
    if period is not None and np.isfinite(period) and period > 0:
        length = period * max(1, math.ceil(span / (20 * period)))
        n = int(span // length)
    else:
        n = 10
        length = span / n if span > 0 else 0.0
    if n < min_batches or length <= 0:
        return math.nan, n
    k = ((t - t[0]) // length).astype(np.int64)
    keep = k < n
    mus = np.array([ft[keep & (k == b)].mean() / fn[keep & (k == b)].mean()
                    for b in range(n)])
    return float(mus.std(ddof=1) / math.sqrt(n)), n


def _job_params(ds, job):
    """job_parameters of the run's job, or None when there is no valid job text."""
    from hpc_mca.analysis.jobinfo import job_parameters
    from hpc_mca.config import JobError

    text = _job_text(ds, job)
    if not text:
        return None, None
    try:
        return text, job_parameters(text)
    except (JobError, TypeError):
        return text, None


def friction_statistics(ds, discard=0.3, job=None):
    """Statistics of the friction records after the running-in, as a dict of floats.

    The first ``discard`` fraction of the record's time span (running-in) is left out.
    Keys: ``mu_mean``, ``mu_std`` (standard deviation of the samples), ``mu_min``,
    ``mu_max`` (friction coefficient, NaN samples ignored; computed from the forces if
    ``friction_coefficient`` is absent), ``mu_stderr`` (standard error of the mean by
    batch means, see :func:`batch_means_stderr`) and ``n_batches``,
    ``friction_force_mean``, ``normal_force_mean`` (N/m), ``mu_ratio_of_means`` (=
    mean friction force / mean normal force), ``qfl_thickness_mean`` (m; NaN if never
    computed), ``qfl_fraction`` (QFL evaluations per kept sample),
    ``sliding_distance`` (m, the top ``vx`` history integrated over the whole record, from
    t = 0), ``sliding_distance_kept`` (m, over the kept window), ``sliding_velocity`` (m/s),
    ``t_start``, ``t_end`` (s, kept window), ``n_samples`` (kept), ``discard``.
    ``job``: TOML text or Job (default: the ``job_text`` attribute of ``ds``).
    """
    from hpc_mca.analysis.run import sparse_series

    if not 0 <= discard < 1:
        raise ValueError("discard must be in [0, 1)")
    t = _time(ds)
    if t.size == 0:
        raise ValueError("empty record")
    t0 = t[0] + discard * (t[-1] - t[0])
    keep = t >= t0
    out = {"discard": float(discard), "t_start": float(t[keep][0]), "t_end": float(t[-1]),
           "n_samples": int(keep.sum())}
    mu = _coefficient(ds)[keep]
    out["mu_mean"], out["mu_std"], out["mu_min"], out["mu_max"] = _stats(mu)
    for key in ("friction_force", "normal_force"):
        if key in ds:
            out[f"{key}_mean"] = _stats(np.asarray(ds[key].values, dtype=float)[keep])[0]
        else:
            out[f"{key}_mean"] = math.nan
    fn = out["normal_force_mean"]
    out["mu_ratio_of_means"] = (out["friction_force_mean"] / fn
                                if np.isfinite(fn) and fn != 0 else math.nan)
    text, params = _job_params(ds, job)
    out["mu_stderr"], out["n_batches"] = math.nan, 0
    if "friction_force" in ds and "normal_force" in ds:
        period = None
        if params is not None and params["V"] and np.isfinite(params["wavelength"]):
            period = float(params["wavelength"]) / abs(float(params["V"]))
        out["mu_stderr"], out["n_batches"] = batch_means_stderr(
            t[keep], np.asarray(ds["friction_force"].values, dtype=float)[keep],
            np.asarray(ds["normal_force"].values, dtype=float)[keep], period)
    q = sparse_series(ds, "qfl_thickness")
    out["qfl_thickness_mean"] = out["qfl_fraction"] = math.nan
    if q is not None:
        qk = q[1][q[0] >= t0]
        out["qfl_thickness_mean"] = float(qk.mean()) if qk.size else math.nan
        out["qfl_fraction"] = qk.size / max(out["n_samples"], 1)
    out["sliding_velocity"] = math.nan
    out["sliding_distance"] = out["sliding_distance_kept"] = math.nan
    if params is not None:
        out["sliding_velocity"] = float(params["V"])
        out["sliding_distance"] = sliding_distance(text, float(t[-1]))
        out["sliding_distance_kept"] = sliding_distance(text, float(t[-1]),
                                                        float(out["t_start"]))
    return out


def running_mean(x, w):
    """Centred running mean of ``x`` over ``w`` samples, NaN-aware (same length)."""
    x = np.asarray(x, dtype=float)
    good = np.isfinite(x)
    kern = np.ones(int(w))
    num = np.convolve(np.where(good, x, 0.0), kern, mode="same")
    den = np.convolve(good.astype(float), kern, mode="same")
    with np.errstate(invalid="ignore", divide="ignore"):
        return num / den


def steady_limits(values, steady, pad=0.12, reach=1.5):
    """y-limits (lo, hi) of a record scaled to its steady part: the 0.5-99.5 % range of
    ``values[steady]`` padded by ``pad`` of its width, widened to take in the rest of the
    record only as far as ``reach`` widths beyond it (so that start-up spikes do not stretch
    the axis; they are clipped)."""
    v = np.asarray(values, dtype=float)
    s = v[np.asarray(steady) & np.isfinite(v)]
    if s.size == 0:
        s = v[np.isfinite(v)]
    if s.size == 0:
        return 0.0, 1.0
    lo, hi = np.percentile(s, [0.5, 99.5])
    w = max(hi - lo, 1e-12 * max(abs(hi), 1.0))
    rest = v[np.isfinite(v)]
    lo = max(min(lo, rest.min()), lo - reach * w)
    hi = min(max(hi, rest.max()), hi + reach * w)
    w = hi - lo
    return float(lo - pad * w), float(hi + pad * w)


def _mark_clipped(ax, t, v, lo, hi, colour):
    """Markers on the axis edges where ``v`` leaves [lo, hi], and a note saying so."""
    notes = []
    for sel, edge, marker, word in ((v > hi, hi, "^", "above"), (v < lo, lo, "v", "below")):
        if np.any(sel):
            ax.plot(t[sel], np.full(int(sel.sum()), edge), ls="none", marker=marker, ms=3,
                    color=colour, clip_on=False, zorder=6)
            ext = np.nanmax(v[sel]) if word == "above" else np.nanmin(v[sel])
            notes.append(f"{int(sel.sum())} samples {word} the axis (to {ext:.3g}), clipped")
    if notes:
        ax.text(0.995, 0.03, "; ".join(notes), transform=ax.transAxes, ha="right",
                va="bottom", fontsize=6.5, color=colour,
                bbox=dict(boxstyle="square,pad=0.1", fc="w", ec="none", alpha=0.8))


def plot_friction(ds, discard=0.3, job=None, smooth=None):
    """Friction coefficient (top) and quasi-fluid-layer thickness (bottom) against time.

    Time in the unit its span calls for (ns for a contact spot), QFL thickness in nm. The
    running-in part (first ``discard`` of the span) is shaded; the mean over the rest is a
    labelled line (± the standard deviation of the samples; the standard error of the mean
    is in the legend too). The μ axis is scaled to the steady part: start-up spikes beyond
    it are clipped and marked on the axis edge, with a note of how many and how far.
    ``smooth``: samples of the running mean drawn over the raw coefficient (default ~1 %
    of the record). Returns a Figure on the Agg canvas.
    """
    from hpc_mca.analysis.run import sparse_series
    from hpc_mca.analysis.spectra import _new_figure
    from hpc_mca.analysis.units import pick_unit, plain_axis

    t = _time(ds)
    mu = _coefficient(ds)
    st = friction_statistics(ds, discard=discard, job=job)
    q = sparse_series(ds, "qfl_thickness")
    has_q = q is not None and q[0].size > 0
    fig = _new_figure((8.0, 5.6 if has_q else 3.4))
    axes = fig.subplots(2 if has_q else 1, 1, sharex=True, squeeze=False)[:, 0]
    ax = axes[0]
    tname, tfac = pick_unit(t[-1] - t[0], "time")
    tn = t / tfac
    ax.plot(tn, mu, color="0.6", lw=0.5, label=r"$\mu = F_x / F_y$ (samples)")
    n = mu.size
    w = int(smooth) if smooth else max(1, n // 100)
    rm = running_mean(mu, w) if (w > 1 and n > w) else mu
    if w > 1 and n > w:
        ax.plot(tn, rm, color="k", lw=1.0, label=f"running mean over {w} samples")
    t_run = st["t_start"] / tfac
    for a in axes:
        a.axvspan(tn[0], t_run, color="tab:orange", alpha=0.12, lw=0)
        a.grid(True, lw=0.3, alpha=0.5)
        plain_axis(a)
    ax.text(0.5 * (tn[0] + t_run), 0.97, "running-in", transform=ax.get_xaxis_transform(),
            ha="center", va="top", fontsize=7, color="tab:orange")
    if np.isfinite(st["mu_mean"]):
        se = (f"; s.e. of the mean {st['mu_stderr']:.2g}"
              if np.isfinite(st.get("mu_stderr", math.nan)) else "")
        ax.hlines(st["mu_mean"], t_run, tn[-1], color="tab:red", lw=1.2,
                  label=fr"mean $\mu$ = {st['mu_mean']:.3f} ± {st['mu_std']:.3f} (s.d.){se}")
    steady = t >= st["t_start"]
    lo, hi = steady_limits(np.where(steady, mu, rm), steady)
    ax.set_ylim(lo, hi)
    _mark_clipped(ax, tn, mu, lo, hi, "tab:purple")
    ax.set_ylabel(r"friction coefficient $\mu$")
    ax.legend(loc="lower left", bbox_to_anchor=(0.0, 1.0), ncol=2, fontsize=7,
              frameon=False, borderaxespad=0.2)
    title = "friction"
    if np.isfinite(st["sliding_velocity"]):
        title += f": V = {st['sliding_velocity']:g} m/s"
    if np.isfinite(st["sliding_distance"]):
        dname, dfac = pick_unit(st["sliding_distance"], "length")
        title += f", sliding distance {st['sliding_distance'] / dfac:.3g} {dname}"
    fig.suptitle(title, fontsize=10)
    if has_q:
        tq, qv = q
        qname, qfac = pick_unit(qv.max(), "length") if qv.max() > 0 else ("nm", 1e-9)
        axq = axes[1]
        axq.plot(tq / tfac, qv / qfac, color="tab:blue", lw=0.8, marker=".", ms=2,
                 label="quasi-fluid layer")
        if np.isfinite(st["qfl_thickness_mean"]):
            axq.hlines(st["qfl_thickness_mean"] / qfac, t_run, tn[-1], color="tab:red",
                       lw=1.2, label=f"mean {st['qfl_thickness_mean'] / qfac:.3g} {qname}")
        axq.legend(loc="lower left", bbox_to_anchor=(0.0, 1.0), fontsize=7, ncol=2,
                   frameon=False, borderaxespad=0.2)
        axq.set_ylabel(f"QFL thickness ({qname})")
    axes[-1].set_xlabel(f"time ({tname})")
    axes[-1].set_xlim(tn[0], tn[-1])
    return fig
