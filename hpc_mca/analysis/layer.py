"""Does the ring of the bodies follow the quasi-fluid layer? Ridge, envelope and correlations.

For one record (a quantity at a sensor) of a contact-spot run: its scalogram, the ridge
within a band around the spectrum's main peak, the envelope, the frequency a body whose
height changes with the layer would ring at, c / (n (H ± δ_QFL(t))), and the lagged
correlations of ridge and envelope with the QFL thickness and the friction coefficient,
each with its surrogate p-value (:mod:`hpc_mca.analysis.ridge`). :func:`layer_analysis`
computes it, :func:`plot_layer_analysis` draws it (one PNG per record in ``hpc-mca
analyze``), :func:`correlation_rows` tabulates it.
"""
import math

import numpy as np

from hpc_mca.analysis.ridge import lagged_correlation, layer_frequency, ridge_envelope

BAND = 1.25           # the ridge is searched within main peak / BAND .. main peak * BAND
ALPHA = 0.05          # significance level of the correlation table

__all__ = ["layer_analysis", "plot_layer_analysis", "correlation_rows", "layer_mode"]


RIDGE_PERIODS = 4      # periods of the ridge frequency in the partner series' moving mean


def _moving_mean(series, window):
    """(t, v) with v replaced by its centred moving mean over ``window`` seconds (samples
    taken as uniform at their median spacing; unchanged for a window under two samples)."""
    from scipy.ndimage import uniform_filter1d

    t, v = np.asarray(series[0], dtype=float), np.asarray(series[1], dtype=float)
    if t.size < 2 or not window > 0:
        return t, v
    k = int(round(window / float(np.median(np.diff(t)))))
    if k < 2 or not np.all(np.isfinite(v)):
        return t, v
    return t, uniform_filter1d(v, size=min(k, v.size), mode="nearest")


def layer_mode(params, f_ridge):
    """(label, c, n) of the thickness mode nearest (in log frequency) to ``f_ridge``:
    half-wave (n = 2) or quarter-wave (n = 4) of the P or S speed of the lower body, of
    height H. None if the job gives no speeds or height."""
    if params is None or not (np.isfinite(params["H"]) and np.isfinite(params["c_p"])):
        return None
    cands = [(f"c_{k}/{n}H", params[f"c_{k}"], n) for k in ("p", "s") for n in (2, 4)]
    return min(cands, key=lambda m: abs(math.log(m[1] / (m[2] * params["H"]) / f_ridge)))


def layer_analysis(ds, sensor, quantity, params=None, band=None, t_start=None,
                   max_lag=None, n_surrogates=199, seed=0, scal=None):
    """Ridge, envelope, layer-mode curves and correlations of ``ds[quantity]`` at
    ``sensor`` (a sensors Dataset in the format-2 layout). ``band`` (Hz, default: ±25 % in
    frequency around the main peak of the record's spectrum after ``t_start``), ``t_start``
    (s: the correlations use the record after it, default all), ``max_lag`` (s, default a
    quarter of that window). Returns a dict with ``scalogram``, ``ridge`` (Dataset),
    ``band``, ``mode`` (see :func:`layer_mode`), ``layer`` ({"+": (t, f), "-": (t, f)}),
    ``correlations`` {(series, against): result of lagged_correlation}, ``t_start``.
    """
    from hpc_mca.analysis.run import sparse_series
    from hpc_mca.analysis.spectra import cwt_scalogram, main_peak, welch_psd

    rec = ds[quantity].sel(sensor=sensor)
    t = np.asarray(rec["time"].values, dtype=float)
    t_start = float(t[0]) if t_start is None else float(t_start)
    if band is None:
        fpk, _ = main_peak(welch_psd(rec.where(rec["time"] >= t_start, drop=True)))
        band = (fpk / BAND, fpk * BAND)
    if scal is None:
        scal = cwt_scalogram(rec, fmin=band[0] / 2, fmax=min(band[1] * 2,
                                                            0.4 / float(np.median(np.diff(t)))))
    rid = ridge_envelope(scal, band=band)
    out = {"scalogram": scal, "ridge": rid, "band": tuple(band), "t_start": t_start,
           "mode": None, "layer": {}, "correlations": {}, "sensor": sensor,
           "quantity": quantity}
    ok = np.isfinite(rid["frequency"].values)
    f_med = float(np.nanmedian(rid["frequency"].values)) if ok.any() else math.nan
    q = sparse_series(ds, "qfl_thickness")
    if math.isfinite(f_med):
        out["mode"] = layer_mode(params, f_med)
    if out["mode"] is not None and q is not None and q[0].size:
        _, c, n = out["mode"]
        for sign, key in ((1, "+"), (-1, "-")):
            out["layer"][key] = (q[0], layer_frequency(c, params["H"], q[1], n, sign))
    late = rid["time"].values >= t_start
    series = {"ridge frequency": (rid["time"].values[late], rid["frequency"].values[late]),
              "envelope": (rid["time"].values[late], rid["amplitude"].values[late])}
    against = {}
    if q is not None:
        against["QFL thickness"] = (q[0][q[0] >= t_start], q[1][q[0] >= t_start])
    if "friction_coefficient" in ds:
        mu = ds["friction_coefficient"]
        against["friction coefficient"] = (t[t >= t_start],
                                           np.asarray(mu.values, dtype=float)[t >= t_start])
    # The ridge and envelope of a Morlet wavelet at f cannot follow changes faster than a
    # few periods of f; unsmoothed, the partner's own fast lines (mu(t) carries the
    # washboard, V/2d = 2 GHz at +-0.5 in the friction scene) would dominate r. Each partner
    # is a moving mean over RIDGE_PERIODS periods of the ridge's median frequency.
    window = RIDGE_PERIODS / f_med if math.isfinite(f_med) and f_med > 0 else 0.0
    out["smoothing"] = window
    for sname, s in series.items():
        for aname, a in against.items():
            try:
                out["correlations"][(sname, aname)] = lagged_correlation(
                    s, _moving_mean(a, window), max_lag=max_lag,
                    n_surrogates=n_surrogates, seed=seed)
            except ValueError as err:          # too short, no overlap, constant: say so
                why = str(err).replace("series a", sname).replace("series b", aname)
                out["correlations"][(sname, aname)] = {"error": why}
    return out


def correlation_rows(res, alpha=ALPHA):
    """Table rows (dicts) of the correlations of :func:`layer_analysis`."""
    rows = []
    for (sname, aname), c in res["correlations"].items():
        row = {"sensor": res["sensor"], "quantity": res["quantity"], "series": sname,
               "against": aname}
        if "error" in c:
            row.update(r=math.nan, lag_s=math.nan, p_value=math.nan, r95=math.nan, n=0,
                       significant="", note=c["error"])
        else:
            row.update(r=c["best_r"], lag_s=c["best_lag"], p_value=c["p_value"],
                       r95=c["threshold_95"], n=c["n"],
                       significant="yes" if c["p_value"] < alpha else "no", note="")
        rows.append(row)
    return rows


def plot_layer_analysis(res, ds, expected=None, title=None):
    """Four panels: the scalogram with the ridge and the band, the ridge frequency with the
    layer-mode curves c / (n (H ± δ)), the envelope with the QFL thickness and μ, and the
    correlations against lag with each one's 95 % surrogate level. Returns a Figure."""
    from matplotlib.colors import LogNorm

    from hpc_mca.analysis.friction import running_mean
    from hpc_mca.analysis.run import sparse_series
    from hpc_mca.analysis.spectra import _new_figure, pretty_unit
    from hpc_mca.analysis.units import pick_unit, plain_axis, scaled_record

    scal, rid = res["scalogram"], res["ridge"]
    f = scal["frequency"].values
    t = scal["time"].values
    tname, tfac = pick_unit(t[-1] - t[0], "time")
    fname, ffac = pick_unit(float(np.nanmedian(rid["frequency"].values))
                            if np.isfinite(rid["frequency"].values).any() else f[-1],
                            "frequency")
    fig = _new_figure((8.5, 10.5))
    gs = fig.add_gridspec(4, 1, height_ratios=[2.2, 1.6, 1.6, 1.8])
    ax0 = fig.add_subplot(gs[0])
    ax1 = fig.add_subplot(gs[1], sharex=ax0)
    ax2 = fig.add_subplot(gs[2], sharex=ax0)
    ax3 = fig.add_subplot(gs[3])
    a = np.asarray(scal.values, dtype=float)
    vmax = np.nanmax(a) if np.isfinite(a).any() and np.nanmax(a) > 0 else 1.0
    mesh = ax0.pcolormesh(t / tfac, f / ffac, np.clip(a, vmax / 1e3, None), shading="nearest",
                          cmap="viridis", norm=LogNorm(vmin=vmax / 1e3, vmax=vmax),
                          rasterized=True)
    ax0.set_yscale("log")
    units = pretty_unit(scal.attrs.get("units", ""))
    fig.colorbar(mesh, ax=ax0, pad=0.01, label=f"wavelet amplitude ({units})" if units
                 else "wavelet amplitude")
    for edge in res["band"]:
        ax0.axhline(edge / ffac, color="w", lw=0.6, ls=":")
    ax0.plot(rid["time"] / tfac, rid["frequency"] / ffac, color="w", lw=1.0, label="ridge")
    ax0.set_ylabel(f"frequency ({fname})")
    plain_axis(ax0, "y", log_too=True)
    ax0.legend(loc="upper right", fontsize=7)
    ax1.plot(rid["time"] / tfac, rid["frequency"] / ffac, color="k", lw=0.9, label="ridge")
    if res["mode"] is not None and res["layer"]:
        label, _, n = res["mode"]
        lab = label.replace(f"/{n}H", "")
        for key, ls in (("+", "--"), ("-", ":")):
            tq, fq = res["layer"][key]
            ax1.plot(tq / tfac, fq / ffac, color="tab:red", ls=ls, lw=1.0,
                     label=f"${lab}/({n}(H {'+' if key == '+' else '−'} δ_{{QFL}}))$")
    ax1.set_ylabel(f"ridge ({fname})")
    ax1.legend(loc="upper right", fontsize=7, ncol=3)
    env, env_unit = scaled_record(rid["amplitude"].values, scal.attrs.get("units", ""))
    env_unit = pretty_unit(env_unit)           # e.g. a stress envelope in MPa, not Pa
    ax2.plot(rid["time"] / tfac, env, color="k", lw=0.9, label="envelope")
    ax2.set_ylabel(f"envelope ({env_unit})" if env_unit else "envelope")
    handles = ax2.get_legend_handles_labels()
    q = sparse_series(ds, "qfl_thickness")
    twin = ax2.twinx()
    if q is not None and q[0].size:
        qname, qfac = pick_unit(q[1].max(), "length") if q[1].max() > 0 else ("nm", 1e-9)
        twin.plot(q[0] / tfac, q[1] / qfac, color="tab:blue", lw=0.8, label="QFL thickness")
        twin.set_ylabel(f"QFL thickness ({qname})", color="tab:blue")
    if "friction_coefficient" in ds:
        tm = np.asarray(ds["time"].values, dtype=float)
        mu = running_mean(np.asarray(ds["friction_coefficient"].values, dtype=float),
                          max(1, tm.size // 100))
        twin2 = ax2.twinx()
        twin2.spines["right"].set_position(("axes", 1.1))
        twin2.plot(tm / tfac, mu, color="tab:orange", lw=0.8, label="μ (running mean)")
        twin2.set_ylabel("friction coefficient μ", color="tab:orange")
        plain_axis(twin2)
    lines = handles[0] + twin.get_legend_handles_labels()[0] + (
        twin2.get_legend_handles_labels()[0] if "friction_coefficient" in ds else [])
    ax2.legend(lines, [ln.get_label() for ln in lines], loc="upper right", fontsize=7,
               ncol=3)
    for ax in (ax0, ax1, ax2):
        ax.axvspan(t[0] / tfac, res["t_start"] / tfac, color="0.5", alpha=0.15, lw=0)
        ax.grid(True, lw=0.3, alpha=0.5)
    for ax in (ax1, ax2, twin):
        plain_axis(ax)
    ax2.set_xlabel(f"time ({tname}); shaded: before the correlation window")
    ax0.set_xlim(t[0] / tfac, t[-1] / tfac)
    colours = {"ridge frequency": "k", "envelope": "tab:green"}
    styles = {"QFL thickness": "-", "friction coefficient": "--"}
    lag_unit = None
    for (sname, aname), c in res["correlations"].items():
        if "error" in c:
            continue
        if lag_unit is None:
            lag_unit = pick_unit(max(abs(c["lags"][0]), abs(c["lags"][-1]), 1e-300), "time")
        lname, lfac = lag_unit
        ax3.plot(c["lags"] / lfac, c["r"], color=colours[sname], ls=styles[aname], lw=0.9,
                 label=f"{sname} vs {aname}: r = {c['best_r']:+.2f} at "
                       f"{c['best_lag'] / lfac:+.3g} {lname}, p = {c['p_value']:.3f}")
        ax3.axhspan(-c["threshold_95"], c["threshold_95"], color=colours[sname], alpha=0.05,
                    lw=0)
    ax3.axhline(0.0, color="0.5", lw=0.5)
    ax3.set_xlabel(f"lag ({lag_unit[0] if lag_unit else 's'}): the second series later")
    ax3.set_ylabel("correlation r")
    ax3.set_ylim(-1, 1)
    ax3.grid(True, lw=0.3, alpha=0.5)
    ax3.legend(fontsize=6.5, loc="lower left")
    ax3.set_title("lagged correlation after the running-in; shaded: 95 % of the max |r| of "
                  "phase-randomised surrogates", fontsize=8)
    plain_axis(ax3)
    fig.suptitle(title or f"{res['sensor']}: {res['quantity']}, ridge within "
                 f"{res['band'][0] / ffac:.3g}–{res['band'][1] / ffac:.3g} {fname}",
                 fontsize=10)
    return fig
