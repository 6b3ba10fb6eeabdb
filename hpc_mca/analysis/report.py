"""Spectral / friction report of a run directory: PNG figures and a summary table.

    hpc-mca analyze RUN_DIR [--out DIR]

or from Python:

    >>> from hpc_mca.analysis.report import analyze_run
    >>> paths = analyze_run("output/friction")              # doctest: +SKIP

Writes into ``out_dir`` (default ``RUN_DIR/analysis``):

* ``psd_<sensor>.png``: Welch PSD of v_x, v_y, stress intensity and pressure of each sensor
  (log PSD vs frequency in GHz, the 3 main peaks labelled, expected frequencies as lines);
* ``scalogram_<sensor>_vx.png``: Morlet time-frequency map of v_x of the main sensor (the
  first whose name contains "probe", else the first sensor);
* ``friction.png`` and ``psd_friction.png`` when the friction records exist;
* ``summary.csv`` (long format: section, sensor, quantity, name, value, unit) and
  ``summary.md`` (the same as readable tables).

A plain (non-friction) run gives the spectra, the scalogram and the tables without the
friction parts; quantities that are absent or constant are skipped or marked.
"""
import csv
import math
import os
import re

import numpy as np

from hpc_mca.analysis.friction import friction_statistics, has_friction, plot_friction
from hpc_mca.analysis.run import open_run
from hpc_mca.analysis.spectra import (GHZ, cwt_scalogram, expected_frequencies,
                                      find_peaks_labelled, job_parameters, plot_scalogram,
                                      plot_spectra, pretty_unit, welch_psd)

QUANTITIES = ("vx", "vy", "stress_intensity", "pressure")
TITLES = {"vx": "$v_x$", "vy": "$v_y$", "stress_intensity": r"$\sigma_{int}$",
          "pressure": "$P$", "friction_coefficient": r"$\mu$",
          "friction_force": "$F_x$", "normal_force": "$F_y$"}
N_PEAKS = 3

__all__ = ["analyze_run", "main_sensor"]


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
    peaks = find_peaks_labelled(psd, n=n)
    return peaks + [(math.nan, math.nan)] * (n - len(peaks))


def analyze_run(run_dir, out_dir=None, nperseg=None, fmax=None, discard=0.3,
                n_peaks=N_PEAKS, dpi=110, scalogram_fmax=None, unit="GHz"):
    """Analyse ``run_dir`` (spectra, scalogram, friction) and return the written paths.

    ``nperseg``/``fmax`` go to :func:`~hpc_mca.analysis.spectra.welch_psd`, ``discard`` (the
    running-in fraction) to :func:`~hpc_mca.analysis.friction.friction_statistics`,
    ``scalogram_fmax`` (Hz) caps the scalogram (default: an eighth of the sampling rate),
    ``unit`` is the frequency unit of the figures ("GHz"; "auto" picks kHz/MHz for
    laboratory-scale runs such as Lamb's problem); the tables are always in GHz.
    """
    run = open_run(run_dir)
    ds = run.sensors
    if ds is None:
        raise FileNotFoundError(f"{os.path.join(str(run_dir), 'sensors.nc')} does not exist")
    out_dir = str(out_dir) if out_dir is not None else os.path.join(str(run_dir), "analysis")
    os.makedirs(out_dir, exist_ok=True)
    job_text = run.job_text or str(ds.attrs.get("job_text", ""))
    notes = []
    try:
        expected = expected_frequencies(job_text) if job_text else {}
        params = job_parameters(job_text) if job_text else {}
    except Exception as err:                       # a job text the parser cannot read
        expected, params = {}, {}
        notes.append(f"expected frequencies unavailable: {err}")
    written = []
    rows = []          # (section, sensor, quantity, name, value, unit)
    peak_table = []    # (sensor, quantity, [(f, v)...], resolution)

    def save(fig, name):
        path = os.path.join(out_dir, name)
        fig.savefig(path, dpi=dpi)
        written.append(path)

    sensors = [str(n) for n in ds["sensor"].values] if "sensor" in ds.dims else []
    quantities = [q for q in QUANTITIES if q in ds and "sensor" in ds[q].dims]
    for sensor in sensors:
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
                rows.append(("peaks", sensor, q, f"peak{i}_frequency", f / GHZ, "GHz"))
                rows.append(("peaks", sensor, q, f"peak{i}_psd", v, psd.attrs["units"]))
            rows.append(("peaks", sensor, q, "resolution", psd.attrs["resolution"] / GHZ,
                         "GHz"))
        if psds:
            fig = plot_spectra(psds, expected=expected, n_peaks=n_peaks, unit=unit,
                               title=f"Welch spectra at sensor {sensor!r}")
            save(fig, f"psd_{_safe(sensor)}.png")

    if sensors and "vx" in quantities:
        main = main_sensor(ds)
        rec = ds["vx"].sel(sensor=main)
        try:
            scal = cwt_scalogram(rec, fmax=scalogram_fmax)
            fig = plot_scalogram(scal, record=rec, expected=expected, unit=unit,
                                 time_unit="ns" if unit == "GHz" else "auto",
                                 title=f"{main}: $v_x$, complex Morlet "
                                       f"({scal.attrs['wavelet']}) scalogram")
            save(fig, f"scalogram_{_safe(main)}_vx.png")
        except ValueError as err:
            notes.append(f"scalogram of {main}/vx: {err}")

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
                rows.append(("peaks", "contact", q, f"peak{i}_frequency", f / GHZ, "GHz"))
                rows.append(("peaks", "contact", q, f"peak{i}_psd", v, psd.attrs["units"]))
            rows.append(("peaks", "contact", q, "resolution",
                         psd.attrs["resolution"] / GHZ, "GHz"))
        if fpsds:
            save(plot_spectra(fpsds, expected=expected, n_peaks=n_peaks, ncols=3, unit=unit,
                              title="Welch spectra of the contact forces"),
                 "psd_friction.png")

    for name, f in expected.items():
        rows.append(("expected", "", "", name, f / GHZ, "GHz"))
    for key, unit in (("c_p", "m s-1"), ("c_s", "m s-1"), ("H", "m"), ("V", "m s-1"),
                      ("wavelength", "m"), ("pressure", "Pa")):
        v = params.get(key, math.nan)
        if isinstance(v, (int, float)) and math.isfinite(v):
            rows.append(("job", "", "", key, v, unit))
    stat_units = {"mu": "1", "force": "N m-1", "qfl_thickness": "m", "qfl_fraction": "1",
                  "distance": "m", "velocity": "m s-1", "t_": "s", "n_samples": "1",
                  "discard": "1"}
    if stats:
        for key, v in stats.items():
            unit = next((u for k, u in stat_units.items() if k in key), "")
            rows.append(("friction", "", "", key, v, unit))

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
            fh.write(f"## Main spectral peaks (GHz, strongest first)\n\n")
            head = " | ".join(f"peak {i}" for i in range(1, n_peaks + 1))
            fh.write(f"| sensor | quantity | {head} | Δf |\n")
            fh.write("|---|---|" + "---:|" * (n_peaks + 1) + "\n")
            for sensor, q, peaks, res in peak_table:
                cells = " | ".join(_num(f / GHZ, 4) if math.isfinite(f) else "–"
                                   for f, _ in peaks)
                fh.write(f"| {sensor} | {q} | {cells} | {_num(res / GHZ, 3)} |\n")
            fh.write("\n")
        if expected:
            fh.write("## Expected frequencies\n\n| line | f (GHz) |\n|---|---:|\n")
            for name, f in expected.items():
                fh.write(f"| {name} | {_num(f / GHZ, 4)} |\n")
            p = params
            parts = [f"{lab} = {_num(p.get(key), 6)} {unit}" for key, lab, unit in
                     (("c_p", "c_p", "m/s"), ("c_s", "c_s", "m/s"), ("H", "H", "m"),
                      ("V", "V", "m/s"), ("wavelength", "λ_r", "m"))
                     if isinstance(p.get(key), (int, float)) and math.isfinite(p.get(key))]
            fh.write("\nfrom " + ", ".join(parts) + " (plane-strain speeds of the lower "
                     "body's material, H = its height)\n\n")
        if stats:
            fh.write(f"## Friction (first {discard:.0%} of the record discarded)\n\n"
                     "| quantity | value |\n|---|---:|\n")
            for key, v in stats.items():
                unit = next((u for k, u in stat_units.items() if k in key), "")
                fh.write(f"| {key} | {_num(v, 4)} {'' if unit == '1' else unit} |\n")
            fh.write("\n")
        if notes:
            fh.write("## Notes\n\n" + "".join(f"* {n}\n" for n in notes) + "\n")
        figs = [os.path.basename(p) for p in written if p.endswith(".png")]
        if figs:
            fh.write("## Figures\n\n" + "".join(f"* `{n}`\n" for n in figs))
    written.append(path)
    return written
