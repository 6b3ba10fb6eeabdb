"""Spectral analysis of sensor records: Welch PSD, Morlet scalogram, expected frequencies.

The friction contact-spot runs (docs/theory.md#the-friction-contact-spot) record v_x, v_y, stress intensity and pressure
at sensors in the lower body; the records are analysed the way nanotribospectroscopy does it:

* remove the mean and the linear trend, Hann window, Welch PSD (:func:`welch_psd`);
* complex Morlet continuous wavelet transform for a time-frequency map (:func:`cwt_scalogram`);
* compare the peaks (:func:`find_peaks_labelled`) with the body eigenfrequencies c/(2H) and
  the roughness frequency V/lambda_r (:func:`expected_frequencies`).

Everything takes SI units (s, Hz); plots show frequency in GHz and time in ns by default.

    >>> from hpc_mca.analysis import open_run
    >>> from hpc_mca.analysis.spectra import welch_psd, find_peaks_labelled, plot_spectra
    >>> run = open_run("output/friction")                                  # doctest: +SKIP
    >>> psd = welch_psd(run.sensors.vx.sel(sensor="probe"), fmax=200e9)    # doctest: +SKIP
    >>> find_peaks_labelled(psd, n=3)                                      # doctest: +SKIP
    [(2.97e10, 1.2e-9), ...]                                 # (frequency Hz, PSD value)
    >>> plot_spectra({"v_x": psd}).savefig("psd.png")                      # doctest: +SKIP

Sampling. Records are written every ``sensor_interval`` steps and the time step is nearly
but not exactly constant, so every function first interpolates the record linearly onto a
uniform grid (:func:`resample_uniform`, step = median sample spacing unless given). A coarser
step (decimation) is preceded by a zero-phase Butterworth low-pass at 0.8 x the new Nyquist
frequency unless ``lowpass=False``: lattice noise above the new Nyquist would otherwise alias
into the GHz band. What was recorded above the *recording* Nyquist frequency has already
aliased and cannot be removed here (record every <= 3 steps, docs/theory.md#the-friction-contact-spot).
"""
import math
import re

import numpy as np

GHZ = 1e9
NS = 1e-9
DEFAULT_WAVELET = "cmor1.5-1.0"

__all__ = [
    "resample_uniform", "detrend_window", "welch_psd", "find_peaks_labelled", "main_peak",
    "summary_peaks",
    "cwt_scalogram", "scalogram_ridge", "cone_of_influence", "expected_frequencies",
    "job_parameters", "plane_strain_speeds", "plot_spectra", "plot_scalogram",
    "pretty_unit", "frequency_unit",
]


# ------------------------------------------------------------------------------ sampling

def _as_dataarray(da, dt=None):
    """A 1-D xarray.DataArray along ``time`` (numpy input: uniform step ``dt``, default 1)."""
    import xarray as xr

    if isinstance(da, xr.DataArray):
        return da
    a = np.asarray(da, dtype=float)
    if a.ndim != 1:
        raise ValueError("numpy input must be 1-D (one record)")
    step = 1.0 if dt is None else float(dt)
    return xr.DataArray(a, dims=("time",), coords={"time": np.arange(a.size) * step})


def _time_dim(da):
    if "time" in da.dims:
        return "time"
    if da.ndim == 1:
        return da.dims[0]
    raise ValueError(f"no time dimension among {da.dims}")


def _seconds(values):
    v = np.asarray(values)
    if np.issubdtype(v.dtype, np.timedelta64):
        return v.astype("timedelta64[ns]").astype(np.int64) * 1e-9
    if np.issubdtype(v.dtype, np.datetime64):
        return (v - v[0]).astype("timedelta64[ns]").astype(np.int64) * 1e-9
    return v.astype(float)


def _record(da):
    """(t, x) float arrays of a 1-D record, non-finite samples dropped, sorted by time."""
    da = _as_dataarray(da)
    if da.ndim != 1:
        raise ValueError(f"expected one record (1-D along time), got dims {da.dims}; "
                         "select a sensor first, e.g. ds.vx.sel(sensor='probe')")
    dim = _time_dim(da)
    t = _seconds(da[dim].values) if dim in da.coords else np.arange(da.size, dtype=float)
    x = np.asarray(da.values, dtype=float)
    ok = np.isfinite(x) & np.isfinite(t)
    t, x = t[ok], x[ok]
    if t.size and np.any(np.diff(t) <= 0):
        order = np.argsort(t, kind="stable")
        t, x = t[order], x[order]
        keep = np.concatenate([[True], np.diff(t) > 0])
        t, x = t[keep], x[keep]
    if t.size < 8:
        raise ValueError(f"record has {t.size} finite samples; at least 8 are needed")
    return t, x


def _lowpass(x, fs, cutoff, order=8):
    """Zero-phase Butterworth low-pass (second-order sections, filtfilt)."""
    from scipy.signal import butter, sosfiltfilt

    if cutoff >= 0.5 * fs:
        return x
    sos = butter(order, cutoff, btype="low", fs=fs, output="sos")
    padlen = min(x.size - 1, 3 * (2 * len(sos) + 1))
    return sosfiltfilt(sos, x, padlen=padlen)


def _uniform(t, x, dt=None, lowpass=True):
    """Linear interpolation onto ``t0 + k dt``; low-pass first when ``dt`` is coarser."""
    native = float(np.median(np.diff(t)))
    if dt is None:
        dt = native
    dt = float(dt)
    if dt <= 0:
        raise ValueError("dt must be positive")
    if dt > 1.01 * native:
        # first onto the native uniform grid, filter there, then onto the coarse grid
        n0 = int(math.floor((t[-1] - t[0]) / native + 1e-9)) + 1
        t0 = t[0] + native * np.arange(n0)
        x0 = np.interp(t0, t, x)
        if lowpass:
            x0 = _lowpass(x0, 1.0 / native, 0.8 * 0.5 / dt)
        t, x = t0, x0
    n = int(math.floor((t[-1] - t[0]) / dt + 1e-9)) + 1
    tu = t[0] + dt * np.arange(n)
    return tu, np.interp(tu, t, x), dt


def resample_uniform(da, dt=None, lowpass=True):
    """The record on a uniform time grid (xarray.DataArray along ``time``).

    ``dt`` defaults to the median sample spacing (no decimation). A larger ``dt`` decimates:
    with ``lowpass`` (default) the record is first low-passed (8th-order Butterworth,
    zero phase, cut-off 0.8 x the new Nyquist frequency 1/(2 dt)). Non-finite samples are
    dropped (interpolated over).
    """
    import xarray as xr

    da = _as_dataarray(da)
    t, x = _record(da)
    tu, xu, dt = _uniform(t, x, dt, lowpass)
    return xr.DataArray(xu, dims=("time",), coords={"time": tu}, name=da.name,
                        attrs={**da.attrs, "sampling_interval": dt})


def _detrend(t, x):
    """x minus its least-squares line in t (mean and linear trend removed)."""
    tc = t - t.mean()
    den = float(np.dot(tc, tc))
    slope = float(np.dot(tc, x - x.mean())) / den if den > 0 else 0.0
    return x - x.mean() - slope * tc


def detrend_window(da, window=True):
    """The record minus its mean and linear trend (least squares in time), Hann-windowed.

    The Hann window is evaluated on the actual sample times, ``0.5 (1 - cos(2 pi (t - t0) /
    (t1 - t0)))``, so it is right for a slightly uneven step too. ``window=False`` only
    detrends. Returns a DataArray on the record's own (finite) samples, attrs kept.
    """
    import xarray as xr

    da = _as_dataarray(da)
    t, x = _record(da)
    y = _detrend(t, x)
    if window:
        y = y * 0.5 * (1.0 - np.cos(2.0 * np.pi * (t - t[0]) / (t[-1] - t[0])))
    return xr.DataArray(y, dims=("time",), coords={"time": t}, name=da.name,
                        attrs=dict(da.attrs))


# ------------------------------------------------------------------------------ Welch PSD

def welch_psd(da, nperseg=None, fmax=None, dt=None, lowpass=True):
    """One-sided Welch power spectral density of a record (xarray.DataArray on ``frequency``).

    The record is put on a uniform grid (:func:`resample_uniform`), its mean and linear trend
    are removed, and ``scipy.signal.welch`` averages Hann-windowed segments of ``nperseg``
    samples with 50 % overlap (default ``nperseg``: a quarter of the record, i.e. 7 segments,
    but at least 256 samples or the whole record). The frequency resolution is
    ``fs / nperseg`` = 1 / segment duration (attribute ``resolution``, Hz).

    ``fmax`` (Hz) crops the result; when it is far below the recording Nyquist frequency the
    record is first decimated (low-passed, see module notes) to a Nyquist frequency of
    2 fmax, which costs nothing in resolution. ``dt`` forces the sampling interval.
    A multi-dimensional input (e.g. ``ds.vx`` with a ``sensor`` dimension) gives one PSD per
    index of the other dimension.
    """
    import xarray as xr
    from scipy.signal import welch

    da = _as_dataarray(da)
    if da.ndim > 1:
        tdim = _time_dim(da)
        other = [d for d in da.dims if d != tdim]
        if len(other) != 1:
            raise ValueError(f"at most one dimension besides time, got {da.dims}")
        parts = [welch_psd(da.isel({other[0]: i}), nperseg, fmax, dt, lowpass)
                 for i in range(da.sizes[other[0]])]
        out = xr.concat(parts, dim=other[0])
        if other[0] in da.coords:
            out = out.assign_coords({other[0]: da[other[0]].values})
        return out
    t, x = _record(da)
    native = float(np.median(np.diff(t)))
    if dt is None and fmax is not None and 0.25 / fmax >= 2.0 * native:
        dt = 0.25 / fmax                       # Nyquist 2 fmax
    tu, xu, dt = _uniform(t, x, dt, lowpass)
    xu = _detrend(tu, xu)
    n = xu.size
    if nperseg is None:
        nperseg = max(min(n, 256), n // 4)
    nperseg = int(min(nperseg, n))
    fs = 1.0 / dt
    f, p = welch(xu, fs=fs, window="hann", nperseg=nperseg, noverlap=nperseg // 2,
                 detrend="constant", scaling="density")
    if fmax is not None:
        keep = f <= fmax * (1 + 1e-12)
        f, p = f[keep], p[keep]
    n_seg = 1 + (n - nperseg) // (nperseg - nperseg // 2) if nperseg < n else 1
    units = da.attrs.get("units", "1")
    name = da.name or "record"
    return xr.DataArray(
        p, dims=("frequency",),
        coords={"frequency": ("frequency", f, {"units": "Hz", "long_name": "frequency"})},
        name=f"psd_{name}",
        attrs={"units": f"({units})2 Hz-1", "long_name": f"power spectral density of {name}",
               "record_units": units, "record_name": str(name),
               "fs": fs, "nperseg": nperseg, "n_segments": n_seg,
               "resolution": fs / nperseg, "duration": float(tu[-1] - tu[0]),
               "window": "hann"})


def find_peaks_labelled(psd, n=5, prominence=1.0, fmin=None, fmax=None, min_separation=4):
    """The ``n`` strongest spectral peaks as ``[(frequency Hz, value), ...]``, strongest first.

    A peak is a local maximum of ``log10(psd)`` that stands at least ``prominence`` decades
    (default 1: a factor 10 in power) both above its surrounding valleys (topographic
    prominence) and above the local noise floor, the median of log10(psd) within +-30 % of
    its frequency (at least +-8 bins). The floor test rejects the spikes of a Welch noise
    floor (7 segments: ~0.5 decade above the median at the extremes of 10^4 bins). The
    zero and first bins are skipped (what is left of the trend lives there), and a peak
    closer than ``min_separation`` bins to a stronger one is dropped (4 bins = the full main
    lobe of the Hann window). The frequency is refined by a parabola through the log-PSD of
    the three bins around the maximum (Gaussian interpolation; a small fraction of the
    resolution for a Hann-windowed tone); the value is that of the peak bin. ``fmin`` /
    ``fmax`` (Hz) restrict the search. Side lobes of a noiseless tone may still count when
    nothing stronger is present: there is always a noise floor in simulation records.
    """
    from scipy.signal import find_peaks

    f = np.asarray(psd["frequency"].values, dtype=float)
    p = np.asarray(psd.values, dtype=float)
    good = np.isfinite(p) & (p > 0)
    if good.sum() < 3:
        return []
    floor = p[good].min() * 1e-3
    logp = np.log10(np.where(good, p, floor))
    idx, _ = find_peaks(logp, prominence=prominence)
    df = f[1] - f[0] if f.size > 1 else 0.0
    sel = (idx >= 2) & good[idx]
    if fmin is not None:
        sel &= f[idx] >= fmin
    if fmax is not None:
        sel &= f[idx] <= fmax
    keep = []
    for i in idx[sel]:
        half = max(0.3 * f[i], 8 * df)
        j0 = np.searchsorted(f, f[i] - half)
        j1 = np.searchsorted(f, f[i] + half, side="right")
        if logp[i] - np.median(logp[j0:j1]) >= prominence:
            keep.append(i)
    idx = np.array(keep, dtype=int)
    idx = idx[np.argsort(p[idx])[::-1]]
    chosen = []
    for i in idx:
        if all(abs(int(i) - j) >= min_separation for j in chosen):
            chosen.append(int(i))
        if len(chosen) == n:
            break
    out = []
    for i in chosen:
        fi = f[i]
        if 0 < i < f.size - 1 and good[i - 1] and good[i + 1]:
            a, b, c = logp[i - 1], logp[i], logp[i + 1]
            den = a - 2.0 * b + c
            if den < 0:
                fi = f[i] + 0.5 * (a - c) / den * df
        out.append((float(fi), float(p[i])))
    return out


def main_peak(psd, fmin=None, fmax=None):
    """(frequency Hz, value) of the spectrum's maximum, the *main peak* of the summaries.

    The zero and first bins (what is left of the removed trend) are skipped; ``fmin`` /
    ``fmax`` restrict the search. The frequency is refined like the peaks of
    :func:`find_peaks_labelled` (a parabola through the log-PSD of the three bins around
    it). Unlike those it needs no prominence: a broad hump that is the spectrum's maximum
    is the main peak even where it stands less than a decade above its surroundings.
    (NaN, NaN) for a spectrum with no positive value.
    """
    f = np.asarray(psd["frequency"].values, dtype=float)
    p = np.asarray(psd.values, dtype=float)
    sel = np.isfinite(p) & (p > 0) & (np.arange(f.size) >= 2)
    if fmin is not None:
        sel &= f >= fmin
    if fmax is not None:
        sel &= f <= fmax
    if not sel.any():
        return math.nan, math.nan
    i = int(np.flatnonzero(sel)[np.argmax(p[sel])])
    fi = f[i]
    # refined only at a local maximum (a neighbour left out of the search may be higher)
    if 0 < i < f.size - 1 and 0 < p[i - 1] <= p[i] and 0 < p[i + 1] <= p[i]:
        a, b, c = np.log10(p[i - 1:i + 2])
        den = a - 2.0 * b + c
        if den < 0:
            fi = f[i] + 0.5 * (a - c) / den * (f[1] - f[0])
    return float(fi), float(p[i])


def summary_peaks(psd, n=3, fmin=None, prominence=1.0):
    """The peaks a summary names: the main peak (:func:`main_peak`, the spectrum's
    maximum) first, then the strongest other prominent peaks (:func:`find_peaks_labelled`)
    more than 4 bins from it; at most ``n``, as [(frequency Hz, value), ...]."""
    fm, vm = main_peak(psd, fmin=fmin)
    if not math.isfinite(fm):
        return []
    f = np.asarray(psd["frequency"].values, dtype=float)
    df = f[1] - f[0] if f.size > 1 else 0.0
    others = [(fp, vp) for fp, vp in find_peaks_labelled(psd, n=n + 1, fmin=fmin,
                                                          prominence=prominence)
              if abs(fp - fm) > 4 * df]
    return [(fm, vm)] + others[:max(n - 1, 0)]


# -------------------------------------------------------------------------- scalogram

def _wavelet_bandwidth(wavelet):
    """(B, C) of a complex Morlet name 'cmorB-C' (B = 1, C = central frequency otherwise)."""
    import pywt

    m = re.fullmatch(r"cmor([0-9.]+)-([0-9.]+)", str(wavelet))
    if m:
        return float(m.group(1)), float(m.group(2))
    return 1.0, float(pywt.central_frequency(wavelet))


def cone_of_influence(frequencies, wavelet=DEFAULT_WAVELET):
    """Distance from the record ends (s) within which the wavelet at each frequency sees the
    edges: sqrt(B) C / f for 'cmorB-C' (where the Gaussian envelope exp(-t^2 / (B s^2))
    of the wavelet has fallen by e), = 1.22 periods for cmor1.5-1.0."""
    b, c = _wavelet_bandwidth(wavelet)
    return math.sqrt(b) * c / np.asarray(frequencies, dtype=float)


def cwt_scalogram(da, frequencies=None, wavelet=DEFAULT_WAVELET, dt=None, lowpass=True,
                  n_frequencies=96, fmin=None, fmax=None, max_time_points=2000):
    """Complex Morlet CWT amplitude map, xarray.DataArray (frequency [Hz], time [s]).

    The record is put on a uniform grid, mean and linear trend removed, and transformed with
    ``pywt.cwt`` at scales ``s = C / (f dt)`` (C = central frequency of the wavelet, 1 for
    'cmor1.5-1.0'). The values are amplitudes: ``2 |W| / sqrt(s)``, so a sinusoid of
    amplitude A maps to A on its ridge, in the record's units. The relative frequency
    resolution of cmorB-C is sigma_f / f = 1 / (pi C sqrt(2 B)) = 18 % for cmor1.5-1.0.

    ``frequencies`` (Hz) default to ``n_frequencies`` log-spaced values from ``fmin`` =
    4 / record duration (the wavelet fits twice into the record) to ``fmax`` = fs / 8.
    The transform is multi-rate: each frequency is computed on the record decimated by a
    power of two (low-passed first unless ``lowpass=False``) to a sampling rate of at least
    8 f, so long records sampled at THz rates stay cheap. The output time axis has at most
    ``max_time_points`` points (uniform); where the working rate is finer, the power is
    averaged over each output interval. Attributes: ``wavelet``, ``units``,
    ``sampling_interval`` (of the uniform record), ``coi_factor`` = sqrt(B) C (cone of
    influence: ``coi_factor / f`` from each end, see :func:`cone_of_influence`).
    """
    import pywt
    import xarray as xr

    da = _as_dataarray(da)
    t, x = _record(da)
    tu, xu, dt = _uniform(t, x, dt, lowpass)
    xu = _detrend(tu, xu)
    fs = 1.0 / dt
    duration = tu[-1] - tu[0]
    if frequencies is None:
        lo = 4.0 / duration if fmin is None else float(fmin)
        hi = fs / 8.0 if fmax is None else float(fmax)
        if not 0 < lo < hi:
            raise ValueError(f"empty frequency range [{lo:g}, {hi:g}] Hz")
        frequencies = np.geomspace(lo, hi, int(n_frequencies))
    frequencies = np.sort(np.asarray(frequencies, dtype=float))
    if np.any(frequencies <= 0) or frequencies[-1] > 0.5 * fs:
        raise ValueError("frequencies must lie in (0, Nyquist]")
    cf = float(pywt.central_frequency(wavelet))
    n_out = int(min(xu.size, max_time_points))
    t_out = np.linspace(tu[0], tu[-1], n_out)
    dt_out = (t_out[1] - t_out[0]) if n_out > 1 else duration
    amp = np.empty((frequencies.size, n_out))
    # decimation level of each frequency: largest k with fs / 2^k >= 8 f
    level = np.maximum(0, np.floor(np.log2(fs / (8.0 * frequencies)))).astype(int)
    sig, tk, dtk, k = xu, tu, dt, 0
    for lev in range(level.max() + 1):
        while k < lev:                         # one more octave down
            if lowpass:
                sig = _lowpass(sig, 1.0 / dtk, 0.8 * 0.5 / (2.0 * dtk))
            sig, tk, dtk, k = sig[::2], tk[::2], 2.0 * dtk, k + 1
        rows = np.nonzero(level == lev)[0]
        if rows.size == 0:
            continue
        scales = cf / (frequencies[rows] * dtk)
        coef, _ = pywt.cwt(sig, scales, wavelet, sampling_period=dtk, method="fft")
        a = 2.0 * np.abs(coef) / np.sqrt(scales)[:, None]
        if dtk >= dt_out or n_out == tk.size:
            for r, row in zip(rows, a):
                amp[r] = np.interp(t_out, tk, row)
        else:                                  # average the power over output intervals
            b = np.clip(np.rint((tk - t_out[0]) / dt_out).astype(int), 0, n_out - 1)
            cnt = np.bincount(b, minlength=n_out)
            for r, row in zip(rows, a):
                pw = np.bincount(b, weights=row * row, minlength=n_out)
                filled = cnt > 0
                m = np.sqrt(pw[filled] / cnt[filled])
                amp[r] = np.interp(t_out, t_out[filled], m)
    b, c = _wavelet_bandwidth(wavelet)
    units = da.attrs.get("units", "1")
    return xr.DataArray(
        amp, dims=("frequency", "time"),
        coords={"frequency": ("frequency", frequencies, {"units": "Hz"}),
                "time": ("time", t_out, {"units": "s"})},
        name=f"cwt_{da.name or 'record'}",
        attrs={"units": units, "long_name": f"wavelet amplitude of {da.name or 'record'}",
               "record_name": str(da.name or "record"), "wavelet": str(wavelet),
               "sampling_interval": dt, "coi_factor": math.sqrt(b) * c})


def scalogram_ridge(scal, exclude_coi=True):
    """Frequency (Hz) of the maximum amplitude at each time (refined by a parabola through the
    three grid points around it, in log frequency); NaN inside the cone of influence of that
    frequency when ``exclude_coi``. An xarray.DataArray on ``time``."""
    f = np.asarray(scal["frequency"].values, dtype=float)
    a = np.asarray(scal.values, dtype=float)
    i = np.argmax(a, axis=0)
    logf = np.log(f)
    ridge = f[i].copy()
    # parabolic refinement of the maximum in log-frequency (grids are log-spaced)
    inner = (i > 0) & (i < f.size - 1)
    j = i[inner]
    cols = np.nonzero(inner)[0]
    y0, y1, y2 = a[j - 1, cols], a[j, cols], a[j + 1, cols]
    den = y0 - 2 * y1 + y2
    with np.errstate(invalid="ignore", divide="ignore"):
        d = np.where(den < 0, 0.5 * (y0 - y2) / den, 0.0)
    d = np.clip(d, -0.5, 0.5)
    step = np.where(d >= 0, logf[np.minimum(j + 1, f.size - 1)] - logf[j],
                    logf[j] - logf[j - 1])
    ridge[cols] = np.exp(logf[j] + d * step)
    if exclude_coi:
        t = scal["time"].values
        coi = scal.attrs.get("coi_factor", 1.0) / ridge
        ridge = np.where((t - t[0] < coi) | (t[-1] - t < coi), np.nan, ridge)
    return scal.isel(frequency=0).copy(data=ridge).rename("ridge").assign_attrs(units="Hz")


# ------------------------------------------------------------------ expected frequencies
# (in hpc_mca.analysis.jobinfo; imported here for the callers of earlier releases)
from hpc_mca.analysis.jobinfo import (expected_frequencies, history_function,  # noqa: E402
                                      job_parameters, plane_strain_speeds)


# ----------------------------------------------------------------------------- plotting

_UNITS = (("THz", 1e12), ("GHz", 1e9), ("MHz", 1e6), ("kHz", 1e3), ("Hz", 1.0))
_QUANTITY_LABELS = {
    "vx": "$v_x$", "vy": "$v_y$", "stress_intensity": r"$\sigma_{int}$",
    "pressure": "$P$", "friction_coefficient": r"$\mu$", "friction_force": "$F_x$",
    "normal_force": "$F_y$",
}
_EXPECTED_LABELS = {
    "c_p/2H": "$c_p/2H$", "c_p/H": "$c_p/H$", "c_s/2H": "$c_s/2H$", "c_s/H": "$c_s/H$",
    "V/lambda_r": r"$V/\lambda_r$", "2V/lambda_r": r"$2V/\lambda_r$", "V/d": "$V/d$",
}
_EXPECTED_COLORS = {"c_p": "tab:blue", "c_s": "tab:green", "V/": "tab:red", "2V": "tab:red"}


def frequency_unit(unit, typical):
    """(name, factor) of a frequency unit; ``"auto"`` picks the largest of THz..Hz in which
    the ``typical`` frequency (Hz: a spectrum's maximum, a map's middle) is at least 1."""
    if unit == "auto":
        from hpc_mca.analysis.units import pick_unit
        return pick_unit(typical, "frequency")
    for name, fac in _UNITS:
        if name == unit:
            return name, fac
    raise ValueError(f"unknown frequency unit {unit!r}")


def _fmt_f(f, fac):
    v = f / fac
    return f"{v:.3g}" if abs(v) < 1000 else f"{v:.0f}"


def _new_figure(figsize):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _expected_color(label):
    for key, col in _EXPECTED_COLORS.items():
        if label.startswith(key):
            return col
    return "0.4"


def pretty_unit(units):
    """Display form of a CF unit string: 'm s-1' -> 'm/s', 'N m-1' -> 'N/m', '1' -> ''."""
    u = str(units or "").strip()
    return {"1": "", "m s-1": "m/s", "N m-1": "N/m", "m s-2": "m/s²"}.get(u, u)


def _squared_unit(units):
    u = pretty_unit(units)
    if not u:
        return ""
    return f"{u}²" if re.fullmatch(r"[A-Za-zµ]+", u) else f"({u})²"


def _axis_fraction(ax, v, vertical):
    lo, hi = ax.get_xlim() if vertical else ax.get_ylim()
    log = (ax.get_xscale() if vertical else ax.get_yscale()) == "log"
    if log:
        return (math.log10(v) - math.log10(lo)) / (math.log10(hi) - math.log10(lo))
    return (v - lo) / (hi - lo)


def _draw_expected(ax, expected, fac, lo, hi, vertical=True):
    """Labelled lines at the expected frequencies inside [lo, hi] (Hz): vertical dashed lines
    labelled along their top (spectra) or horizontal ones labelled at the right (maps).
    Labels of lines closer than ~3 % of the axis are staggered so that they do not overlap;
    fundamentals are dashed, second harmonics dotted."""
    from matplotlib.transforms import blended_transform_factory

    items = [(label, f) for label, f in (expected or {}).items()
             if np.isfinite(f) and lo <= f <= hi]
    items.sort(key=lambda it: it[1])
    last, slot = -1.0, 0
    for label, f in items:
        col = _expected_color(label)
        ls = ":" if (label.endswith("/H") or label.startswith("2V")) else "--"
        text = f"{_EXPECTED_LABELS.get(label, label)} {_fmt_f(f, fac)}"
        frac = _axis_fraction(ax, f / fac, vertical)
        slot = slot + 1 if frac - last < 0.03 else 0
        last = frac
        if vertical:
            ax.axvline(f / fac, color=col, lw=0.9, ls=ls, alpha=0.8, zorder=1)
            tr = blended_transform_factory(ax.transData, ax.transAxes)
            ha = ("right", "left")[slot % 2]
            y = 0.985 - 0.22 * (slot // 2)
            ax.text(f / fac, y, text, transform=tr, rotation=90, va="top", ha=ha,
                    fontsize=6.5, color=col, clip_on=True, zorder=5,
                    bbox=dict(boxstyle="square,pad=0.05", fc="w", ec="none", alpha=0.7))
        else:
            ax.axhline(f / fac, color="w", lw=0.9, ls=ls, alpha=0.85)
            tr = blended_transform_factory(ax.transAxes, ax.transData)
            x = 0.995 - 0.16 * slot
            ax.text(x, f / fac, text, transform=tr, va="center", ha="right",
                    fontsize=7, color="w", clip_on=True, zorder=5,
                    bbox=dict(boxstyle="round,pad=0.15", fc="k", ec="none", alpha=0.45))


def _psd_axes(ax, psd, expected, n_peaks, unit, xscale, fmin, title, prominence):

    f = psd["frequency"].values
    p = np.asarray(psd.values, dtype=float)
    hi = float(f[-1]) if f.size else 1.0
    pos = f > 0
    good = pos & np.isfinite(p) & (p > 0)
    name, fac = frequency_unit(unit, main_peak(psd)[0] if good.sum() > 2 else hi)
    rec = psd.attrs.get("record_name", "")
    qlabel = _QUANTITY_LABELS.get(rec, rec)
    ax.set_title(title if title is not None else qlabel, fontsize=10)
    ax.set_xlabel(f"frequency ({name})")
    ru = _squared_unit(psd.attrs.get("record_units", ""))
    ax.set_ylabel(f"PSD ({ru}/Hz)" if ru else "PSD (1/Hz)")
    if not good.any():
        ax.text(0.5, 0.5, "no signal (constant record)", transform=ax.transAxes,
                ha="center", va="center", color="0.4")
        ax.set_xticks([])
        ax.set_yticks([])
        return []
    lo = float(fmin) if fmin is not None else float(f[pos][0])
    ax.plot(f[good] / fac, p[good], color="k", lw=0.9, zorder=3)
    ax.set_yscale("log")
    ax.set_xscale(xscale)
    ax.set_xlim(lo / fac if xscale == "log" else 0.0, hi / fac)
    pv = p[good & (f >= lo)]
    if pv.size:
        # headroom: the highest peak label sits at ~70 % of the height, the labels of the
        # expected lines above it
        ymax, ymin = pv.max(), max(pv.min(), pv.max() * 1e-12)
        bottom = math.log10(ymin / 3)
        top = bottom + (math.log10(ymax * 4) - bottom) / 0.7
        ax.set_ylim(10 ** bottom, 10 ** top)
    from hpc_mca.analysis.units import plain_axis

    plain_axis(ax, "x", log_too=True)
    ax.grid(True, which="major", lw=0.4, alpha=0.5)
    ax.grid(True, which="minor", axis="x", lw=0.2, alpha=0.3)
    _draw_expected(ax, expected, fac, lo, hi)
    peaks = summary_peaks(psd, n=n_peaks, fmin=lo, prominence=prominence) if n_peaks else []
    placed = []                                  # (axis fraction, height) of labels
    for i, (fp, vp) in enumerate(peaks):
        ax.plot([fp / fac], [vp * 1.6], marker="v", color="tab:orange", ms=5, zorder=4)
        frac = _axis_fraction(ax, fp / fac, True)
        lift = 4 + 9 * sum(1 for fr, v in placed if abs(fr - frac) < 0.04 and v >= vp / 30)
        placed.append((frac, vp))
        ax.annotate(f"{_fmt_f(fp, fac)}", (fp / fac, vp * 1.6), xytext=(0, lift),
                    textcoords="offset points", ha="center", va="bottom", fontsize=7,
                    color="tab:orange", fontweight="bold" if i == 0 else "normal",
                    zorder=6)
    res = psd.attrs.get("resolution")
    if res:
        ax.text(0.01, 0.015, f"Δf = {_fmt_f(res, fac)} {name}, "
                f"{psd.attrs.get('n_segments', '?')} seg.", transform=ax.transAxes,
                fontsize=6.5, color="0.35", va="bottom")
    return peaks


def plot_spectra(psds, expected=None, n_peaks=3, unit="auto", xscale="log", fmin=None,
                 title=None, ncols=2, prominence=1.0):
    """Welch spectra on log axes (PSD vs frequency in GHz), one panel per spectrum.

    ``psds``: a PSD DataArray (from :func:`welch_psd`), a list of them, or a dict
    ``{panel title: psd}``. ``expected`` (``{label: Hz}``, from :func:`expected_frequencies`)
    is drawn as labelled dashed vertical lines; the ``n_peaks`` strongest peaks are marked
    and labelled with their frequency. ``unit``: "auto" (default: the unit in which the main
    peak is at least 1, GHz for a contact spot, kHz for a laboratory wave problem) or a unit;
    ``xscale``: "log" (default; covers the roughness and eigenfrequency decades) or
    "linear". Returns a matplotlib Figure on the Agg canvas (``fig.savefig(path)``).
    """
    import xarray as xr

    if isinstance(psds, xr.DataArray):
        psds = {None: psds}
    elif not isinstance(psds, dict):
        psds = {None: p for p in psds} if len(psds) == 1 else \
            {p.attrs.get("record_name", str(i)): p for i, p in enumerate(psds)}
    n = len(psds)
    ncols = max(1, min(ncols, n))
    nrows = math.ceil(n / ncols)
    fig = _new_figure((5.2 * ncols, 3.4 * nrows))
    axes = fig.subplots(nrows, ncols, squeeze=False)
    for ax, (label, psd) in zip(axes.flat, psds.items()):
        _psd_axes(ax, psd, expected, n_peaks, unit, xscale, fmin, label, prominence)
    for ax in list(axes.flat)[n:]:
        ax.set_visible(False)
    if title:
        fig.suptitle(title, fontsize=11)
    return fig


def plot_scalogram(scal, record=None, expected=None, unit="auto", time_unit="auto",
                   dynamic_range=1e3, title=None, cmap="jet"):
    """Time-frequency map of a :func:`cwt_scalogram` result: time in the unit its span calls
    for (``time_unit`` "auto", or "ps", "ns", "us", "ms", "s"), frequency likewise (``unit``,
    see :func:`plot_spectra`) on
    a log axis, wavelet amplitude in a log colour scale spanning ``dynamic_range`` below the
    maximum; the cone of influence is hatched and the ``expected`` frequencies are drawn as
    labelled horizontal lines. With ``record`` (the DataArray transformed) the signal is shown
    above the map on the same time axis. Returns a Figure on the Agg canvas.
    """
    from matplotlib.colors import LogNorm

    f = scal["frequency"].values
    t = scal["time"].values
    a = np.asarray(scal.values, dtype=float)
    name, fac = frequency_unit(unit, math.sqrt(float(f[0]) * float(f[-1])))
    from hpc_mca.analysis.units import pick_unit, plain_axis, unit_factor

    if time_unit == "auto":
        tl, tfac = pick_unit(float(t[-1] - t[0]), "time")
    else:
        tl, tfac = time_unit.replace("us", "µs"), unit_factor(time_unit, "time")
    if record is not None:
        fig = _new_figure((8.0, 6.0))
        ax0, ax = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [1, 3]})
        from hpc_mca.analysis.units import scaled_record

        rt, rx = _record(record)
        rx, ru = scaled_record(rx, record.attrs.get("units", ""))
        ax0.plot(rt / tfac, rx, color="k", lw=0.5)
        plain_axis(ax0, "y")
        rec = record.name or ""
        ru = pretty_unit(ru)
        ax0.set_ylabel(f"{_QUANTITY_LABELS.get(rec, rec)} ({ru})" if ru else
                       _QUANTITY_LABELS.get(rec, rec))
        ax0.grid(True, lw=0.3, alpha=0.5)
    else:
        fig = _new_figure((8.0, 4.6))
        ax = fig.subplots()
        ax0 = None
    vmax = np.nanmax(a) if np.isfinite(a).any() and np.nanmax(a) > 0 else 1.0
    norm = LogNorm(vmin=vmax / dynamic_range, vmax=vmax)
    mesh = ax.pcolormesh(t / tfac, f / fac, np.clip(a, vmax / dynamic_range, None),
                         shading="nearest", cmap=cmap, norm=norm, rasterized=True)
    ax.set_yscale("log")
    ax.set_ylim(f[0] / fac, f[-1] / fac)
    ax.set_xlim(t[0] / tfac, t[-1] / tfac)
    plain_axis(ax, log_too=True)
    coi = scal.attrs.get("coi_factor", 1.0) / f
    left = np.minimum(t[0] + coi, t[-1])
    right = np.maximum(t[-1] - coi, t[0])
    kw = dict(facecolor="none", edgecolor="w", hatch="//", lw=0.0, alpha=0.6)
    ax.fill_betweenx(f / fac, t[0] / tfac, left / tfac, **kw)
    ax.fill_betweenx(f / fac, right / tfac, t[-1] / tfac, **kw)
    ax.plot(left / tfac, f / fac, color="w", lw=0.8)
    ax.plot(right / tfac, f / fac, color="w", lw=0.8)
    _draw_expected(ax, expected, fac, f[0], f[-1], vertical=False)
    ax.set_xlabel(f"time ({tl})")
    ax.set_ylabel(f"frequency ({name})")
    cb = fig.colorbar(mesh, ax=[ax0, ax] if ax0 is not None else ax, pad=0.01, aspect=30)
    cu = pretty_unit(scal.attrs.get("units", ""))
    cb.set_label(f"wavelet amplitude ({cu})" if cu else "wavelet amplitude")
    ttl = title if title is not None else \
        f"{scal.attrs.get('record_name', '')}: {scal.attrs.get('wavelet', '')} scalogram"
    (ax0 if ax0 is not None else ax).set_title(ttl, fontsize=10)
    return fig
