"""Side-by-side spectra and friction records of several runs of one contact spot (regimes).

    hpc-mca compare RUN_DIR RUN_DIR [...] [--out DIR] [--sensor probe] [--until SECONDS]

or from Python:

    >>> from hpc_mca.analysis.compare import compare_runs
    >>> compare_runs(["output/friction", "output/friction_nobond"], "compare")  # doctest: +SKIP

Writes ``compare.png`` (Welch PSD of v_x and v_y of one sensor, one curve per run, with the
expected frequencies of the first run; running-mean friction coefficient and QFL thickness
over time) and ``compare.csv`` / ``compare.md``: per run the friction statistics after the
running-in, the three main peaks of each component, and how the spectral power splits
between the *sliding band* (below 2 GHz: roughness frequency V/lambda_r, its harmonics,
stick-slip) and the *elastic band* (2 GHz up to the Nyquist frequency: body eigenmodes, wave
trains of individual asperity events). Those two numbers are what separates a regime of
continuous re-bonding (quasi-fluid layer) from one of breaking only (wear particles) in the
records: the frequencies of the peaks are set by the bodies and stay, their weights move.
The rms amplitude per decade band (0.3-3, 3-30, 30-300 GHz and above) follows where the
energy goes: adhesive junctions that weld and are sheared again emit short, broadband wave
trains, so their regime is loud above 30 GHz.
"""
import csv
import math
import os

import numpy as np

from hpc_mca.analysis.friction import friction_statistics, has_friction
from hpc_mca.analysis.run import open_run
from hpc_mca.analysis.spectra import (GHZ, NS, _new_figure, expected_frequencies,
                                      find_peaks_labelled, welch_psd)

SLIDING_BAND = 2.0e9          # Hz: upper edge of the sliding band (V/lambda_r ~ 0.1-1 GHz)
COLORS = ("tab:red", "tab:blue", "tab:green", "tab:purple", "tab:orange")

# decade bands (Hz) of the rms table: sliding (roughness line and harmonics), body modes,
# short wave trains of junction events, lattice band of the automata
DECADES = ((0.3e9, 3e9), (3e9, 3e10), (3e10, 3e11), (3e11, math.inf))

__all__ = ["band_fractions", "band_rms", "compare_runs", "DECADES", "SLIDING_BAND"]


def band_fractions(psd, edge=SLIDING_BAND):
    """(fraction of the PSD's integral below ``edge`` Hz, fraction above), zero frequency
    excluded. ``psd``: DataArray from :func:`~hpc_mca.analysis.spectra.welch_psd`."""
    f = np.asarray(psd["frequency"].values, dtype=float)
    p = np.asarray(psd.values, dtype=float)
    ok = f > 0
    total = float(np.sum(p[ok]))
    if not total > 0:
        return math.nan, math.nan
    low = float(np.sum(p[ok & (f < edge)])) / total
    return low, 1.0 - low


def band_rms(psd, bands=DECADES):
    """rms amplitude (units of the record) in each (lo, hi] band of a one-sided PSD:
    sqrt(integral of the PSD over the band). ``psd``: DataArray from welch_psd."""
    f = np.asarray(psd["frequency"].values, dtype=float)
    p = np.asarray(psd.values, dtype=float)
    df = f[1] - f[0]
    return [float(np.sqrt(np.sum(p[(f > lo) & (f <= hi)]) * df)) for lo, hi in bands]


def _band_name(lo, hi):
    def g(x):
        return "inf" if math.isinf(x) else f"{x / GHZ:g}"
    return f"{g(lo)}-{g(hi)}GHz"


def _label(run, run_dir):
    name = (run.sensors.attrs.get("job_name") if run.sensors is not None else None)
    return str(name or os.path.basename(os.path.normpath(str(run_dir))))


def _running_mean(x, w):
    good = np.isfinite(x)
    k = np.ones(w)
    num = np.convolve(np.where(good, x, 0.0), k, mode="same")
    den = np.convolve(good.astype(float), k, mode="same")
    with np.errstate(invalid="ignore", divide="ignore"):
        return num / den


COMPARED = ("vx", "vy", "stress_intensity")
_TITLES = {"vx": "$v_x$", "vy": "$v_y$", "stress_intensity": r"stress intensity $\sigma_{int}$",
           "pressure": "pressure $P$"}


def compare_runs(run_dirs, out_dir, sensor="probe", discard=0.3, labels=None, dpi=110,
                 until=None, quantities=None):
    """Compare runs (see module docstring); returns the written paths. ``until`` (s): use
    each record up to that time only, so that runs of different lengths are compared over
    the same window (``discard`` then applies to that window). ``quantities``: the
    recorded quantities whose spectra are compared (default v_x, v_y, stress intensity).
    ValueError (before anything is written) for a missing sensor or too short a window."""
    from hpc_mca.analysis.run import sparse_series
    from hpc_mca.analysis.spectra import main_peak
    from hpc_mca.analysis.units import pick_unit, plain_axis

    if len(run_dirs) < 2:
        raise ValueError("compare needs at least two run directories")
    quantities = tuple(quantities) if quantities else COMPARED
    runs = [open_run(d) for d in run_dirs]
    for d, r in zip(run_dirs, runs):
        if r.sensors is None:
            raise FileNotFoundError(f"{os.path.join(str(d), 'sensors.nc')} does not exist")
        if until is not None:
            r.sensors = r.sensors.sel(time=slice(None, until))
            if "qfl_time" in r.sensors.dims:
                r.sensors = r.sensors.sel(qfl_time=slice(None, until))
            if r.sensors.sizes["time"] < 16:
                raise ValueError(f"{d}: fewer than 16 records up to t = {until:g} s")
        if sensor not in list(r.sensors["sensor"].values):
            raise ValueError(f"{d}: no sensor named {sensor!r}; it has "
                             + ", ".join(str(n) for n in r.sensors["sensor"].values))
        missing = [q for q in quantities if q not in r.sensors]
        if missing:
            raise ValueError(f"{d}: no {missing[0]} in its sensor file")
    if not labels:
        labels = [_label(r, d) for r, d in zip(runs, run_dirs)]
        if len(set(labels)) < len(labels):      # the same job in several directories
            labels = [f"{lab} ({os.path.basename(os.path.normpath(str(d)))})"
                      for lab, d in zip(labels, run_dirs)]
    labels = list(labels)
    os.makedirs(out_dir, exist_ok=True)
    rows = []
    psds = {q: [] for q in quantities}
    for label, run in zip(labels, runs):
        ds = run.sensors
        t = np.asarray(ds["time"].values, dtype=float)
        keep = t >= t[0] + discard * (t[-1] - t[0])
        row = {"run": label}
        if has_friction(ds):
            st = friction_statistics(ds, discard=discard, job=run.job_text or None)
            row.update(mu=st["mu_ratio_of_means"], mu_stderr=st["mu_stderr"],
                       qfl_nm=st["qfl_thickness_mean"] / 1e-9)
        for comp in quantities:
            rec = ds[comp].sel(sensor=sensor).isel(time=np.flatnonzero(keep))
            psd = welch_psd(rec)
            psds[comp].append(psd)
            units = ds[comp].attrs.get("units", "")
            fm = main_peak(psd)[0]
            peaks = [fm] + [f for f, _ in find_peaks_labelled(psd, n=3)
                            if abs(f - fm) > 4 * psd.attrs["resolution"]][:2]
            row[f"{comp}_main_peak_GHz"] = fm / GHZ
            row[f"{comp}_peaks_GHz"] = " ".join(f"{f / GHZ:.2f}" for f in peaks)
            low, high = band_fractions(psd)
            row[f"{comp}_sliding_band"] = low
            row[f"{comp}_elastic_band"] = high
            row[f"{comp}_rms_{units.replace(' ', '')}"] = float(
                np.std(np.asarray(rec.values, dtype=float)))
            for (lo, hi), r in zip(DECADES, band_rms(psd)):
                row[f"{comp}_rms_{_band_name(lo, hi)}"] = r
        rows.append(row)

    expected = {}
    try:
        expected = expected_frequencies(runs[0].job_text) if runs[0].job_text else {}
    except (TypeError, ValueError):
        expected = {}
    ncol = len(quantities)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(4.4 * max(ncol, 2), 8.2), dpi=110)   # laid out by hand below
    FigureCanvasAgg(fig)
    gs = fig.add_gridspec(2, max(ncol, 2) * 2)
    spec_axes = [fig.add_subplot(gs[0, 2 * k:2 * k + 2]) for k in range(ncol)]
    half = max(ncol, 2)
    ax_mu = fig.add_subplot(gs[1, :half])
    ax_q = fig.add_subplot(gs[1, half:])
    colours = [COLORS[k % len(COLORS)] for k in range(len(runs))]
    for ax, comp in zip(spec_axes, quantities):
        for k, psd in enumerate(psds[comp]):
            f = np.asarray(psd["frequency"].values) / GHZ
            ok = f > 0
            ax.loglog(f[ok], np.asarray(psd.values)[ok], color=colours[k], lw=0.8,
                      alpha=0.85)
        lo_f = ax.get_xlim()[0]
        for name, fe in expected.items():
            ax.axvline(fe / GHZ, color="0.55", ls="--", lw=0.5, zorder=0)
            ax.text(fe / GHZ, 0.99, _EXPECTED_SHORT.get(name, name), rotation=90, va="top",
                    ha="right", fontsize=6, color="0.35", transform=ax.get_xaxis_transform())
        ax.axvspan(lo_f, SLIDING_BAND / GHZ, color="tab:orange", alpha=0.08, lw=0)
        ax.set_xlim(lo_f, None)
        ax.set_xlabel("frequency (GHz)")
        u = _squared(psds[comp][0].attrs.get("record_units", ""))
        ax.set_ylabel(f"PSD ({u}/Hz)")
        ax.set_title(f"{_TITLES.get(comp, comp)} at '{sensor}'", fontsize=9)
        ax.grid(True, which="both", lw=0.3, alpha=0.4)
        plain_axis(ax, "x", log_too=True)
    t_span = max(float(r.sensors["time"].values[-1] - r.sensors["time"].values[0])
                 for r in runs)
    tname, tfac = pick_unit(t_span, "time")
    for k, (label, run) in enumerate(zip(labels, runs)):
        ds = run.sensors
        if not has_friction(ds):
            continue
        t = np.asarray(ds["time"].values, dtype=float)
        ft = np.asarray(ds["friction_force"].values, dtype=float)
        fn = np.asarray(ds["normal_force"].values, dtype=float)
        w = max(1, t.size // 50)
        with np.errstate(invalid="ignore", divide="ignore"):
            mu = _running_mean(ft, w) / _running_mean(fn, w)
        ax_mu.plot(t / tfac, mu, color=colours[k], lw=1.0)
        q = sparse_series(ds, "qfl_thickness")
        if q is not None:
            ax_q.plot(q[0] / tfac, q[1] / 1e-9, color=colours[k], lw=0.9)
    ax_mu.set_ylabel(r"$\mu$ (running means of $F_x$ and $F_y$, 2 % of the record)")
    ax_q.set_ylabel("quasi-fluid layer thickness (nm)")
    for ax in (ax_mu, ax_q):
        ax.set_xlabel(f"time ({tname})")
        ax.grid(True, lw=0.3, alpha=0.4)
        plain_axis(ax)
    # one legend for the whole figure, under the title: the runs' names in full
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color=c, lw=2) for c in colours]
    fig.legend(handles, labels, loc="upper center", ncol=min(len(labels), 3), fontsize=9,
               frameon=False, bbox_to_anchor=(0.5, 1.0))
    fig.subplots_adjust(top=0.9, bottom=0.07, hspace=0.3, wspace=1.2, left=0.07,
                        right=0.98)
    written = [os.path.join(out_dir, "compare.png")]
    fig.savefig(written[0], dpi=dpi)

    keys = list(dict.fromkeys(k for r in rows for k in r))
    path = os.path.join(out_dir, "compare.csv")
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    written.append(path)
    path = os.path.join(out_dir, "compare.md")
    with open(path, "w") as f:
        f.write(f"# Runs compared (sensor '{sensor}', first {discard:.0%} of each record "
                "left out)\n\nmu: mean friction force / mean normal force, ± (mu_stderr) "
                "its batch-means standard error; main peak: the maximum of the Welch "
                "spectrum\n\n| " + " | ".join(keys) + " |\n|" + "---|" * len(keys) + "\n")
        for r in rows:
            f.write("| " + " | ".join(_fmt(r.get(k)) for k in keys) + " |\n")
    written.append(path)
    return written


_EXPECTED_SHORT = {"c_p/2H": "$c_p/2H$", "c_p/H": "$c_p/H$", "c_s/2H": "$c_s/2H$",
                   "c_s/H": "$c_s/H$", "V/lambda_r": r"$V/\lambda_r$",
                   "2V/lambda_r": r"$2V/\lambda_r$", "V/d": "$V/d$"}


def _squared(units):
    from hpc_mca.analysis.spectra import _squared_unit

    return _squared_unit(units) or "1"


def _fmt(v):
    if isinstance(v, float):
        return "" if math.isnan(v) else f"{v:.4g}"
    return "" if v is None else str(v)
