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


def compare_runs(run_dirs, out_dir, sensor="probe", discard=0.3, labels=None, dpi=110,
                 until=None):
    """Compare runs (see module docstring); returns the written paths. ``until`` (s): use
    each record up to that time only, so that runs of different lengths are compared over
    the same window (``discard`` then applies to that window)."""
    if len(run_dirs) < 2:
        raise ValueError("compare needs at least two run directories")
    runs = [open_run(d) for d in run_dirs]
    for d, r in zip(run_dirs, runs):
        if r.sensors is None:
            raise FileNotFoundError(f"{os.path.join(str(d), 'sensors.nc')} does not exist")
        if until is not None:
            r.sensors = r.sensors.sel(time=slice(None, until))
            if r.sensors.sizes["time"] < 16:
                raise ValueError(f"{d}: fewer than 16 records up to t = {until:g} s")
        if sensor not in list(r.sensors["sensor"].values):
            raise ValueError(f"{d}: no sensor named {sensor!r}")
    labels = list(labels) if labels else [_label(r, d) for r, d in zip(runs, run_dirs)]
    os.makedirs(out_dir, exist_ok=True)
    rows = []
    psds = {"vx": [], "vy": []}
    for label, run in zip(labels, runs):
        ds = run.sensors
        t = np.asarray(ds["time"].values, dtype=float)
        keep = t >= t[0] + discard * (t[-1] - t[0])
        row = {"run": label}
        if has_friction(ds):
            st = friction_statistics(ds, discard=discard, job=run.job_text)
            row.update(mu=st["mu_ratio_of_means"], mu_stderr=st["mu_stderr"],
                       qfl_nm=st["qfl_thickness_mean"] / 1e-9)
        for comp in ("vx", "vy"):
            rec = ds[comp].sel(sensor=sensor).isel(time=np.flatnonzero(keep))
            psd = welch_psd(rec)
            psds[comp].append(psd)
            peaks = find_peaks_labelled(psd, n=3)
            row[f"{comp}_peaks_GHz"] = " ".join(f"{f / GHZ:.2f}" for f, _ in peaks)
            low, high = band_fractions(psd)
            row[f"{comp}_sliding_band"] = low
            row[f"{comp}_elastic_band"] = high
            row[f"{comp}_rms"] = float(np.std(np.asarray(rec.values, dtype=float)))
            for (lo, hi), r in zip(DECADES, band_rms(psd)):
                row[f"{comp}_rms_{_band_name(lo, hi)}"] = r
        rows.append(row)

    fig = _new_figure((10.5, 7.0))
    axes = fig.subplots(2, 2)
    expected = {}
    try:
        expected = expected_frequencies(runs[0].job_text) if runs[0].job_text else {}
    except Exception:
        expected = {}
    for ax, comp in zip(axes[0], ("vx", "vy")):
        for k, (label, psd) in enumerate(zip(labels, psds[comp])):
            f = np.asarray(psd["frequency"].values) / GHZ
            ok = f > 0
            ax.loglog(f[ok], np.asarray(psd.values)[ok], color=COLORS[k % len(COLORS)],
                      lw=0.9, label=label)
        for name, fe in expected.items():
            ax.axvline(fe / GHZ, color="0.5", ls="--", lw=0.6)
            ax.text(fe / GHZ, 0.98, name, rotation=90, va="top", ha="right", fontsize=6,
                    color="0.35", transform=ax.get_xaxis_transform())
        ax.axvspan(ax.get_xlim()[0], SLIDING_BAND / GHZ, color="tab:orange", alpha=0.08,
                   lw=0)
        ax.set_xlabel("frequency (GHz)")
        ax.set_ylabel(f"PSD of {comp} at '{sensor}' ((m/s)$^2$/Hz)")
        ax.set_title(f"Welch spectrum of $v_{comp[1]}$ (shaded: sliding band < "
                     f"{SLIDING_BAND / GHZ:g} GHz)", fontsize=8)
        ax.legend(fontsize=7)
        ax.grid(True, which="both", lw=0.3, alpha=0.4)
    ax_mu, ax_q = axes[1]
    for k, (label, run) in enumerate(zip(labels, runs)):
        ds = run.sensors
        if not has_friction(ds):
            continue
        t = np.asarray(ds["time"].values, dtype=float) / NS
        ft = np.asarray(ds["friction_force"].values, dtype=float)
        fn = np.asarray(ds["normal_force"].values, dtype=float)
        w = max(1, t.size // 50)
        with np.errstate(invalid="ignore", divide="ignore"):
            mu = _running_mean(ft, w) / _running_mean(fn, w)
        col = COLORS[k % len(COLORS)]
        ax_mu.plot(t, mu, color=col, lw=1.0, label=label)
        if "qfl_thickness" in ds:
            q = np.asarray(ds["qfl_thickness"].values, dtype=float)
            ok = np.isfinite(q)
            ax_q.plot(t[ok], q[ok] / 1e-9, color=col, lw=0.9, label=label)
    ax_mu.set_xlabel("time (ns)")
    ax_mu.set_ylabel(r"$\mu$ = running mean $F_x$ / running mean $F_y$")
    ax_mu.legend(fontsize=7)
    ax_q.set_xlabel("time (ns)")
    ax_q.set_ylabel("quasi-fluid layer thickness (nm)")
    for ax in (ax_mu, ax_q):
        ax.grid(True, lw=0.3, alpha=0.4)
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
                "left out)\n\n| " + " | ".join(keys) + " |\n|" + "---|" * len(keys) + "\n")
        for r in rows:
            f.write("| " + " | ".join(_fmt(r.get(k)) for k in keys) + " |\n")
    written.append(path)
    return written


def _fmt(v):
    if isinstance(v, float):
        return "" if math.isnan(v) else f"{v:.4g}"
    return "" if v is None else str(v)
