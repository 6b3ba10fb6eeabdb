"""Friction records of a contact-spot run: statistics and a time plot.

A friction run (PHYSICS.md 4.6) adds time series (dimension ``time`` only) to sensors.nc:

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
    from hpc_mca.analysis.spectra import history_function, job_parameters

    try:
        h = job_parameters(job)["vx_history"]
    except Exception:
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


def friction_statistics(ds, discard=0.3, job=None):
    """Statistics of the friction records after the running-in, as a dict of floats.

    The first ``discard`` fraction of the record's time span (running-in) is left out.
    Keys: ``mu_mean``, ``mu_std``, ``mu_min``, ``mu_max`` (friction coefficient, NaN samples
    ignored; computed from the forces if ``friction_coefficient`` is absent),
    ``friction_force_mean``, ``normal_force_mean`` (N/m), ``mu_ratio_of_means`` (=
    mean friction force / mean normal force), ``qfl_thickness_mean`` (m, nan-aware; NaN if
    never computed), ``qfl_fraction`` (share of kept samples with a QFL value),
    ``sliding_distance`` (m, the top ``vx`` history integrated over the whole record, from
    t = 0), ``sliding_distance_kept`` (m, over the kept window), ``sliding_velocity`` (m/s),
    ``t_start``, ``t_end`` (s, kept window), ``n_samples`` (kept), ``discard``.
    ``job``: TOML text (default: the ``job_text`` attribute of ``ds``).
    """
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
    text = _job_text(ds, job)
    out["mu_stderr"], out["n_batches"] = math.nan, 0
    if "friction_force" in ds and "normal_force" in ds:
        period = None
        if text:
            from hpc_mca.analysis.spectra import job_parameters
            try:
                jp = job_parameters(text)
                period = float(jp["wavelength"]) / float(jp["V"])
            except Exception:
                period = None
        out["mu_stderr"], out["n_batches"] = batch_means_stderr(
            t[keep], np.asarray(ds["friction_force"].values, dtype=float)[keep],
            np.asarray(ds["normal_force"].values, dtype=float)[keep], period)
    if "qfl_thickness" in ds:
        q = np.asarray(ds["qfl_thickness"].values, dtype=float)[keep]
        ok = np.isfinite(q)
        out["qfl_thickness_mean"] = float(q[ok].mean()) if ok.any() else math.nan
        out["qfl_fraction"] = float(ok.mean()) if q.size else math.nan
    else:
        out["qfl_thickness_mean"] = math.nan
        out["qfl_fraction"] = math.nan
    out["sliding_velocity"] = math.nan
    out["sliding_distance"] = out["sliding_distance_kept"] = math.nan
    if text:
        from hpc_mca.analysis.spectra import job_parameters
        try:
            out["sliding_velocity"] = float(job_parameters(text)["V"])
        except Exception:
            pass
        out["sliding_distance"] = sliding_distance(text, float(t[-1]))
        out["sliding_distance_kept"] = sliding_distance(text, float(t[-1]),
                                                        float(out["t_start"]))
    return out


def plot_friction(ds, discard=0.3, job=None, smooth=None):
    """Friction coefficient (top) and quasi-fluid-layer thickness in nm (bottom) vs time in
    ns; the running-in part (first ``discard`` of the span) is shaded and the mean over the
    rest drawn as a labelled line. ``smooth``: samples of a running mean drawn over the raw
    coefficient (default ~1 % of the record). Returns a Figure on the Agg canvas."""
    from hpc_mca.analysis.spectra import NS, _new_figure

    t = _time(ds)
    mu = _coefficient(ds)
    st = friction_statistics(ds, discard=discard, job=job)
    has_q = "qfl_thickness" in ds and np.isfinite(
        np.asarray(ds["qfl_thickness"].values, dtype=float)).any()
    fig = _new_figure((8.0, 5.6 if has_q else 3.4))
    axes = fig.subplots(2 if has_q else 1, 1, sharex=True, squeeze=False)[:, 0]
    ax = axes[0]
    tn = t / NS
    ax.plot(tn, mu, color="0.55", lw=0.5, label=r"$\mu = F_x / F_y$")
    n = mu.size
    w = int(smooth) if smooth else max(1, n // 100)
    if w > 1 and n > w:
        good = np.isfinite(mu)
        kern = np.ones(w)
        num = np.convolve(np.where(good, mu, 0.0), kern, mode="same")
        den = np.convolve(good.astype(float), kern, mode="same")
        with np.errstate(invalid="ignore", divide="ignore"):
            ax.plot(tn, num / den, color="k", lw=1.0, label=f"running mean ({w} samples)")
    t_run = st["t_start"] / NS
    for a in axes:
        a.axvspan(tn[0], t_run, color="tab:orange", alpha=0.12, lw=0)
        a.grid(True, lw=0.3, alpha=0.5)
    ax.text(0.5 * (tn[0] + t_run), 0.97, "running-in", transform=ax.get_xaxis_transform(),
            ha="center", va="top", fontsize=7, color="tab:orange")
    if np.isfinite(st["mu_mean"]):
        ax.hlines(st["mu_mean"], t_run, tn[-1], color="tab:red", lw=1.2,
                  label=fr"mean $\mu$ = {st['mu_mean']:.3f} ± {st['mu_std']:.3f}")
    ax.set_ylabel(r"friction coefficient $\mu$")
    ax.legend(loc="lower left", bbox_to_anchor=(0.0, 1.0), ncol=3, fontsize=7,
              frameon=False, borderaxespad=0.2)
    title = "friction"
    if np.isfinite(st["sliding_velocity"]):
        title += f": V = {st['sliding_velocity']:g} m/s"
    if np.isfinite(st["sliding_distance"]):
        title += f", sliding distance {st['sliding_distance'] / 1e-9:.3g} nm"
    fig.suptitle(title, fontsize=10)
    if has_q:
        q = np.asarray(ds["qfl_thickness"].values, dtype=float)
        ok = np.isfinite(q)
        axq = axes[1]
        axq.plot(tn[ok], q[ok] / 1e-9, color="tab:blue", lw=0.8, marker=".", ms=2)
        if np.isfinite(st["qfl_thickness_mean"]):
            axq.hlines(st["qfl_thickness_mean"] / 1e-9, t_run, tn[-1], color="tab:red",
                       lw=1.2, label=f"mean {st['qfl_thickness_mean'] / 1e-9:.3g} nm")
            axq.legend(loc="lower left", bbox_to_anchor=(0.0, 1.0), fontsize=7,
                       frameon=False, borderaxespad=0.2)
        axq.set_ylabel("QFL thickness (nm)")
    axes[-1].set_xlabel("time (ns)")
    axes[-1].set_xlim(tn[0], tn[-1])
    return fig
