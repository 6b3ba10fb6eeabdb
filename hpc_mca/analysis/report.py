"""Spectral / friction report of a run directory: PNG figures and a summary table.

    hpc-mca analyze RUN_DIR [--out DIR] [--sensor NAME ...] [--quantity Q ...]

or from Python:

    >>> from hpc_mca.analysis.report import analyze_run
    >>> paths = analyze_run("output/friction", sensors=["probe"])          # doctest: +SKIP

Writes into ``out_dir`` (default ``RUN_DIR/analysis``), for the selected sensors (default
all) and quantities (default all of v_x, v_y, stress intensity, pressure):

* ``psd_<sensor>.png``: Welch PSD of each quantity at the sensor (log PSD vs frequency, the
  main peak (the spectrum's maximum) and the next strongest peaks labelled, the expected
  frequencies as lines);
* ``scalogram_<sensor>_<quantity>.png``: complex Morlet time-frequency map of each;
* ``ridge_<sensor>_<quantity>.png`` (runs with friction records): the scalogram ridge
  within ±25 % of the main peak, its envelope, the frequency c / (n (H ± δ_QFL(t))) of the
  nearest thickness mode of a body whose height changes with the quasi-fluid layer, and the
  lagged correlations of ridge and envelope with the QFL thickness and μ, with their
  surrogate p-values (:mod:`hpc_mca.analysis.layer`);
* ``friction.png`` and ``psd_friction.png`` when the friction records exist;
* ``summary.csv`` (long format: section, sensor, quantity, name, value, unit) and
  ``summary.md`` (the same as readable tables, with the correlation table).

Units on every axis follow the data (ns / nm / GHz for a contact spot, µs / kHz for a
laboratory-scale wave problem). A plain (non-friction) run gives the spectra, the scalograms
and the tables without the friction parts; quantities that are absent or constant are
skipped or marked.
"""
import csv
import math
import os
import re

import numpy as np

from hpc_mca.analysis.friction import friction_statistics, has_friction, plot_friction
from hpc_mca.analysis.jobinfo import expected_frequencies, job_parameters
from hpc_mca.analysis.layer import (ALPHA, correlation_rows, layer_analysis,
                                    plot_layer_analysis)
from hpc_mca.analysis.run import open_run
from hpc_mca.analysis.units import pick_unit
from hpc_mca.analysis.spectra import (GHZ, cwt_scalogram, plot_scalogram, plot_spectra,
                                      pretty_unit, summary_peaks, welch_psd)

QUANTITIES = ("vx", "vy", "stress_intensity", "pressure")
TITLES = {"vx": "$v_x$", "vy": "$v_y$", "stress_intensity": r"$\sigma_{int}$",
          "pressure": "$P$", "friction_coefficient": r"$\mu$",
          "friction_force": "$F_x$", "normal_force": "$F_y$"}
N_PEAKS = 3

__all__ = ["analyze_run", "main_sensor", "check_selection", "SelectionError", "QUANTITIES"]


def _safe(name):
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", str(name)).strip("_") or "sensor"


def main_sensor(ds):
    """Name of the sensor whose v_x is the main record: the first named like "probe"."""
    names = [str(n) for n in ds["sensor"].values]
    for n in names:
        if "probe" in n.lower():
            return n
    return names[0]


def _num(v, digits=6):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return ""
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    return f"{float(v):.{digits}g}"


def _psd_row(psd, n):
    peaks = summary_peaks(psd, n=n)
    return peaks + [(math.nan, math.nan)] * (n - len(peaks))


class SelectionError(ValueError):
    """A sensor or quantity asked for that the sensor file does not have."""


def check_selection(ds, sensors=None, quantities=None):
    """(sensors, quantities) selected in ``ds``; :class:`SelectionError` naming what is
    unknown and what the file has."""
    have_s = [str(n) for n in ds["sensor"].values] if "sensor" in ds.dims else []
    have_q = [q for q in QUANTITIES if q in ds and "sensor" in ds[q].dims]
    sensors = list(sensors) if sensors else have_s
    quantities = list(quantities) if quantities else have_q
    for what, got, have in (("sensor", sensors, have_s), ("quantity", quantities, have_q)):
        bad = [g for g in got if g not in have]
        if bad:
            raise SelectionError(f"--{what} {bad[0]!r}: not in the sensor file; it has "
                             + (", ".join(have) if have else "none"))
    return sensors, quantities


def analyze_run(run_dir, out_dir=None, nperseg=None, fmax=None, discard=0.3,
                n_peaks=N_PEAKS, dpi=110, scalogram_fmax=None, unit="auto", sensors=None,
                quantities=None, n_surrogates=199, max_lag=None, band=None):
    """Analyse ``run_dir`` (spectra, scalograms, ridges, friction) and return the paths
    written.

    ``sensors`` / ``quantities``: what to analyse (names; default all). ``nperseg`` /
    ``fmax`` go to :func:`~hpc_mca.analysis.spectra.welch_psd`, ``discard`` (the running-in
    fraction) to :func:`~hpc_mca.analysis.friction.friction_statistics` and to the start of
    the correlation window, ``scalogram_fmax`` (Hz) caps the scalograms (default: an eighth
    of the sampling rate), ``unit`` is the frequency unit of the figures ("auto": chosen
    from the data; the tables too). ``n_surrogates``, ``max_lag`` (s), ``band`` (Hz
    pair, the ridge's search band; default ±25 % around each record's main peak) go to
    :func:`~hpc_mca.analysis.layer.layer_analysis`. ValueError for an unknown sensor or
    quantity (:class:`SelectionError`, before anything is written).
    """
    from hpc_mca.config import JobError

    run = open_run(run_dir)
    ds = run.sensors
    if ds is None:
        raise FileNotFoundError(f"{os.path.join(str(run_dir), 'sensors.nc')} does not exist")
    sel_sensors, quantities = check_selection(ds, sensors, quantities)
    out_dir = str(out_dir) if out_dir is not None else os.path.join(str(run_dir), "analysis")
    os.makedirs(out_dir, exist_ok=True)
    job_text = run.job_text or str(ds.attrs.get("job_text", ""))
    notes = []
    try:
        expected = expected_frequencies(job_text) if job_text else {}
        params = job_parameters(job_text) if job_text else {}
    except (JobError, TypeError) as err:           # a job text the parser cannot read
        expected, params = {}, {}
        notes.append(f"expected frequencies unavailable: {err}")
    written = []
    rows = []          # (section, sensor, quantity, name, value, unit)
    peak_table = []    # (sensor, quantity, [(f, v)...], resolution)

    def save(fig, name):
        path = os.path.join(out_dir, name)
        fig.savefig(path, dpi=dpi)
        written.append(path)

    for sensor in sel_sensors:
        psds = {}
        for q in quantities:
            da = ds[q].sel(sensor=sensor)
            try:
                psd = welch_psd(da, nperseg=nperseg, fmax=fmax)
            except ValueError as err:
                notes.append(f"{sensor}/{q}: {err}")
                continue
            units = pretty_unit(ds[q].attrs.get("units", ""))
            psds[f"{sensor}: {TITLES.get(q, q)}" + (f" ({units})" if units else "")] = psd
            peaks = _psd_row(psd, n_peaks)
            peak_table.append((sensor, q, peaks, psd.attrs["resolution"]))
            for i, (f, v) in enumerate(peaks, 1):
                rows.append(("peaks", sensor, q, f"peak{i}_frequency", f, "Hz"))
                rows.append(("peaks", sensor, q, f"peak{i}_psd", v, psd.attrs["units"]))
            rows.append(("peaks", sensor, q, "resolution", psd.attrs["resolution"],
                         "Hz"))
        if psds:
            fig = plot_spectra(psds, expected=expected, n_peaks=n_peaks, unit=unit,
                               title=f"Welch spectra at sensor {sensor!r}")
            save(fig, f"psd_{_safe(sensor)}.png")

    t_all = np.asarray(ds["time"].values, dtype=float)
    t_start = float(t_all[0] + discard * (t_all[-1] - t_all[0])) if t_all.size else 0.0
    corr_rows = []
    for sensor in sel_sensors:
        for q in quantities:
            rec = ds[q].sel(sensor=sensor)
            tag = f"{_safe(sensor)}_{_safe(q)}"
            vals = np.asarray(rec.values, dtype=float)
            if np.isfinite(vals).sum() >= 8 and not np.nanstd(vals) > 0:
                notes.append(f"scalogram of {sensor}/{q}: constant record, skipped")
                continue
            try:
                scal = cwt_scalogram(rec, fmax=scalogram_fmax)
            except ValueError as err:
                notes.append(f"scalogram of {sensor}/{q}: {err}")
                continue
            fig = plot_scalogram(scal, record=rec, expected=expected, unit=unit,
                                 title=f"{sensor}: {TITLES.get(q, q)}, complex Morlet "
                                       f"({scal.attrs['wavelet']}) scalogram")
            save(fig, f"scalogram_{tag}.png")
            if not has_friction(ds):
                continue
            try:
                res = layer_analysis(ds, sensor, q, params or None, band=band,
                                     t_start=t_start, max_lag=max_lag,
                                     n_surrogates=n_surrogates)
            except ValueError as err:
                notes.append(f"ridge of {sensor}/{q}: {err}")
                continue
            save(plot_layer_analysis(res, ds, expected), f"ridge_{tag}.png")
            for row in correlation_rows(res):
                corr_rows.append(row)
                name = f"r[{row['series']} vs {row['against']}]"
                rows.append(("correlation", sensor, q, name, row["r"], "1"))
                rows.append(("correlation", sensor, q, name.replace("r[", "lag["),
                             row["lag_s"], "s"))
                rows.append(("correlation", sensor, q, name.replace("r[", "p["),
                             row["p_value"], "1"))

    stats = None
    if has_friction(ds):
        stats = friction_statistics(ds, discard=discard, job=job_text or None)
        save(plot_friction(ds, discard=discard, job=job_text or None), "friction.png")
        fpsds = {}
        for q in ("friction_coefficient", "friction_force", "normal_force"):
            if q not in ds or ds[q].dims != ("time",):
                continue
            try:
                psd = welch_psd(ds[q], nperseg=nperseg, fmax=fmax)
            except ValueError as err:
                notes.append(f"friction/{q}: {err}")
                continue
            units = pretty_unit(ds[q].attrs.get("units", ""))
            fpsds[TITLES[q] + (f" ({units})" if units else "")] = psd
            peaks = _psd_row(psd, n_peaks)
            peak_table.append(("contact", q, peaks, psd.attrs["resolution"]))
            for i, (f, v) in enumerate(peaks, 1):
                rows.append(("peaks", "contact", q, f"peak{i}_frequency", f, "Hz"))
                rows.append(("peaks", "contact", q, f"peak{i}_psd", v, psd.attrs["units"]))
            rows.append(("peaks", "contact", q, "resolution",
                         psd.attrs["resolution"], "Hz"))
        if fpsds:
            save(plot_spectra(fpsds, expected=expected, n_peaks=n_peaks, ncols=3, unit=unit,
                              title="Welch spectra of the contact forces"),
                 "psd_friction.png")

    for name, f in expected.items():
        rows.append(("expected", "", "", name, f, "Hz"))
    for key, u in (("c_p", "m s-1"), ("c_s", "m s-1"), ("H", "m"), ("V", "m s-1"),
                   ("wavelength", "m"), ("pressure", "Pa")):
        v = params.get(key, math.nan)
        if isinstance(v, (int, float)) and math.isfinite(v):
            rows.append(("job", "", "", key, v, u))
    stat_units = {"mu": "1", "force": "N m-1", "qfl_thickness": "m", "qfl_fraction": "1",
                  "distance": "m", "velocity": "m s-1", "t_": "s", "n_samples": "1",
                  "discard": "1"}
    if stats:
        for key, v in stats.items():
            su = next((u for k, u in stat_units.items() if k in key), "")
            rows.append(("friction", "", "", key, v, su))

    # frequencies of the tables in the unit of the records' main peaks (GHz for a contact
    # spot, kHz for a laboratory wave problem)
    mains = [pk[0][0] for _, _, pk, _ in peak_table if math.isfinite(pk[0][0])]
    fname, ffac = pick_unit(float(np.median(mains)) if mains else GHZ, "frequency")
    rows = [(r[0], r[1], r[2], r[3], r[4] / ffac, fname) if r[5] == "Hz" else r
            for r in rows]
    path = os.path.join(out_dir, "summary.csv")
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["section", "sensor", "quantity", "name", "value", "unit"])
        for r in rows:
            w.writerow([r[0], r[1], r[2], r[3], _num(r[4]), r[5]])
    written.append(path)

    path = os.path.join(out_dir, "summary.md")
    with open(path, "w") as fh:
        fh.write(f"# Spectral analysis of `{ds.attrs.get('job_name', os.path.basename(str(run_dir)))}`\n\n")
        if peak_table:
            fh.write(f"## Spectral peaks ({fname})\n\nmain: the maximum of the Welch spectrum "
                     "(zero and first bins left out); then the strongest other peaks that "
                     "stand a decade above their surroundings.\n\n")
            head = " | ".join(["main"] + [f"peak {i}" for i in range(2, n_peaks + 1)])
            fh.write(f"| sensor | quantity | {head} | Δf |\n")
            fh.write("|---|---|" + "---:|" * (n_peaks + 1) + "\n")
            for sensor, q, peaks, res in peak_table:
                cells = " | ".join(_num(f / ffac, 4) if math.isfinite(f) else "–"
                                   for f, _ in peaks)
                fh.write(f"| {sensor} | {q} | {cells} | {_num(res / ffac, 3)} |\n")
            fh.write("\n")
        if expected:
            fh.write(f"## Expected frequencies\n\n| line | f ({fname}) |\n|---|---:|\n")
            for name, f in expected.items():
                fh.write(f"| {name} | {_num(f / ffac, 4)} |\n")
            p = params
            parts = [f"{lab} = {_num(p.get(key), 6)} {unit}" for key, lab, unit in
                     (("c_p", "c_p", "m/s"), ("c_s", "c_s", "m/s"), ("H", "H", "m"),
                      ("V", "V", "m/s"), ("wavelength", "λ_r", "m"))
                     if isinstance(p.get(key), (int, float)) and math.isfinite(p.get(key))]
            fh.write("\nfrom " + ", ".join(parts) + " (plane-strain speeds of the lower "
                     "body's material, H = its height)\n\n")
        if corr_rows:
            fh.write(f"## Ridge and envelope against the layer and μ (after the first "
                     f"{discard:.0%}; p: share of {n_surrogates} phase-randomised "
                     f"surrogates with a larger max |r|; significant at p < {ALPHA})\n\n"
                     "| sensor | quantity | series | against | r | lag (ns) | p | "
                     "95 % surrogate | significant |\n|---|---|---|---|---:|---:|---:|---:|---|\n")
            for r in corr_rows:
                lag = _num(r["lag_s"] / 1e-9, 3) if math.isfinite(r["lag_s"]) else ""
                fh.write(f"| {r['sensor']} | {r['quantity']} | {r['series']} | "
                         f"{r['against']} | {_num(r['r'], 3)} | {lag} | "
                         f"{_num(r['p_value'], 3)} | {_num(r['r95'], 3)} | "
                         f"{r['significant'] or r['note']} |\n")
            n_sig = sum(r["significant"] == "yes" for r in corr_rows)
            n_test = sum(r["significant"] in ("yes", "no") for r in corr_rows)
            fh.write(f"\n{n_sig} of {n_test} tests significant; {ALPHA * n_test:.1f} are "
                     "expected by chance alone at this level when nothing is related "
                     "(each test is right at its level; many together are not).\n\n")
        if stats:
            fh.write(f"## Friction (first {discard:.0%} of the record discarded)\n\n"
                     "| quantity | value |\n|---|---:|\n")
            for key, v in stats.items():
                su = next((u for k, u in stat_units.items() if k in key), "")
                fh.write(f"| {key} | {_num(v, 4)} {'' if su == '1' else su} |\n")
            fh.write("\n")
        if notes:
            fh.write("## Notes\n\n" + "".join(f"* {n}\n" for n in notes) + "\n")
        figs = [os.path.basename(p) for p in written if p.endswith(".png")]
        if figs:
            fh.write("## Figures\n\n" + "".join(f"* `{n}`\n" for n in figs))
    written.append(path)
    return written
