"""Scalogram ridge and envelope of a record, and their lagged correlation with slow series.

A contact spot rings at the eigenfrequencies of its bodies; when the quasi-fluid layer (QFL)
grows, the bodies' effective heights change and so does the frequency of the ring. This
module follows that: the *ridge* (frequency of the largest wavelet amplitude at each time,
optionally within a band around one line) and the *envelope* (that amplitude) of a complex
Morlet scalogram (:func:`hpc_mca.analysis.spectra.cwt_scalogram`), the frequency a body of
height H ± δ(t) would ring at (:func:`layer_frequency`), and the correlation of ridge and
envelope with the QFL thickness or the friction coefficient at a range of lags, with its
significance against surrogates that keep each series' spectrum (:func:`lagged_correlation`).

    >>> from hpc_mca.analysis.spectra import cwt_scalogram
    >>> from hpc_mca.analysis.ridge import ridge_envelope, lagged_correlation
    >>> scal = cwt_scalogram(run.sensors.vx.sel(sensor="probe"))          # doctest: +SKIP
    >>> rid = ridge_envelope(scal, band=(5e9, 12e9))                       # doctest: +SKIP
    >>> q = run.sensors.qfl_thickness                                      # doctest: +SKIP
    >>> lagged_correlation(rid.frequency, q, max_lag=2e-9)["p_value"]      # doctest: +SKIP

Significance. Neighbouring samples of these series are strongly correlated (a slow layer,
a smoothed ridge), so the textbook p-value of a Pearson r, which assumes independent samples,
would call most pairs of unrelated series related. Here the statistic is the largest |r| over
all lags tried, and its null distribution comes from the same statistic computed between the
first series and *phase-randomised surrogates* of the second (same power spectrum, hence the
same autocorrelation, random Fourier phases): p = (1 + #{surrogates >= observed}) /
(1 + n_surrogates). ``method="shuffle"`` permutes the samples instead (destroys the
autocorrelation too: only right for white series; kept for comparison).
"""
import math

import numpy as np

__all__ = ["ridge_envelope", "layer_frequency", "common_grid", "lagged_correlation",
           "phase_surrogates"]


def _log_parabola(a, f, rows):
    """Peak position (log f) and height of a parabola through the three amplitudes around
    each column's maximum ``rows``; at the edges, the grid point itself."""
    n_f, n_t = a.shape
    cols = np.arange(n_t)
    logf = np.log(f)
    peak_f = f[rows].copy()
    peak_a = a[rows, cols].copy()
    inner = (rows > 0) & (rows < n_f - 1)
    j, c = rows[inner], cols[inner]
    y0, y1, y2 = a[j - 1, c], a[j, c], a[j + 1, c]
    den = y0 - 2.0 * y1 + y2
    with np.errstate(invalid="ignore", divide="ignore"):
        d = np.where(den < 0, 0.5 * (y0 - y2) / den, 0.0)
    d = np.clip(d, -0.5, 0.5)
    # log-spaced grids: a uniform step in log f; otherwise the local step on each side
    step = np.where(d >= 0, logf[np.minimum(j + 1, n_f - 1)] - logf[j], logf[j] - logf[j - 1])
    peak_f[inner] = np.exp(logf[j] + d * step)
    peak_a[inner] = y1 - 0.25 * (y0 - y2) * d
    return peak_f, peak_a


def ridge_envelope(scal, band=None, exclude_coi=True):
    """Ridge frequency (Hz) and envelope amplitude of a scalogram, an xarray.Dataset on the
    scalogram's ``time`` with variables ``frequency`` and ``amplitude`` (record units).

    At each time the largest wavelet amplitude within ``band`` = (f_lo, f_hi) Hz (default:
    all frequencies) is located and refined by a parabola through its three neighbours in
    log frequency. For a tone of amplitude A the envelope is A (the scalogram's
    normalisation); an amplitude modulation slower than the wavelet's bandwidth passes
    (see the tests for the attenuation of a faster one). With ``exclude_coi`` both are NaN
    where the ridge frequency's cone of influence reaches the record's ends.
    """
    import xarray as xr

    f = np.asarray(scal["frequency"].values, dtype=float)
    t = np.asarray(scal["time"].values, dtype=float)
    a = np.asarray(scal.values, dtype=float)
    if band is not None:
        sel = (f >= band[0]) & (f <= band[1])
        if sel.sum() < 3:
            raise ValueError(f"band [{band[0]:g}, {band[1]:g}] Hz holds fewer than 3 of the "
                             "scalogram's frequencies")
        f, a = f[sel], a[sel]
    rows = np.argmax(np.where(np.isfinite(a), a, -np.inf), axis=0)
    pf, pa = _log_parabola(a, f, rows)
    if exclude_coi:
        coi = scal.attrs.get("coi_factor", 1.0) / pf
        inside = (t - t[0] < coi) | (t[-1] - t < coi)
        pf = np.where(inside, np.nan, pf)
        pa = np.where(inside, np.nan, pa)
    units = scal.attrs.get("units", "1")
    name = scal.attrs.get("record_name", "record")
    return xr.Dataset(
        {"frequency": ("time", pf, {"units": "Hz", "long_name": f"ridge frequency of {name}"}),
         "amplitude": ("time", pa, {"units": units,
                                    "long_name": f"wavelet envelope of {name}"})},
        coords={"time": ("time", t, {"units": "s"})},
        attrs={"record_name": name, "band": tuple(band) if band is not None else (),
               "wavelet": scal.attrs.get("wavelet", "")})


def layer_frequency(c, height, delta, n=2, sign=1):
    """Frequency (Hz) of the n-th fraction mode c / (n (H + sign * delta)) of a body of
    height ``height`` (m) whose height changes by the layer thickness ``delta`` (m, array):
    n = 2 a half-wave (both faces held alike), n = 4 a quarter-wave thickness resonance."""
    return c / (n * (height + sign * np.asarray(delta, dtype=float)))


def _series(x):
    """(t, v) float arrays of a 1-D DataArray on its own coordinate, or of a (t, v) pair;
    finite samples only, sorted by time."""
    if isinstance(x, tuple):
        t, v = (np.asarray(a, dtype=float) for a in x)
    else:
        dim = x.dims[0]
        t = np.asarray(x[dim].values, dtype=float)
        v = np.asarray(x.values, dtype=float)
    ok = np.isfinite(t) & np.isfinite(v)
    t, v = t[ok], v[ok]
    order = np.argsort(t, kind="stable")
    return t[order], v[order]


def _bin_means(t, v, grid, step):
    """Mean of the samples within half a step of each grid time (linear interpolation where
    a bin holds none): a finer series is averaged, not aliased, onto a coarser grid."""
    k = np.rint((t - grid[0]) / step).astype(np.int64)
    inside = (k >= 0) & (k < grid.size)
    cnt = np.bincount(k[inside], minlength=grid.size)
    tot = np.bincount(k[inside], weights=v[inside], minlength=grid.size)
    out = np.interp(grid, t, v)
    has = cnt > 0
    out[has] = tot[has] / cnt[has]
    return out


def common_grid(a, b, step=None):
    """Both series on one uniform time grid over their overlap: (grid, a_values, b_values).

    ``step`` defaults to the coarser of the two median sample spacings; the finer series is
    averaged over each step. a, b : DataArrays on a time coordinate, or (t, v) pairs.
    """
    ta, va = _series(a)
    tb, vb = _series(b)
    if ta.size < 4 or tb.size < 4:
        raise ValueError("each series needs at least 4 finite samples")
    lo, hi = max(ta[0], tb[0]), min(ta[-1], tb[-1])
    if not hi > lo:
        raise ValueError("the two series do not overlap in time")
    if step is None:
        step = max(float(np.median(np.diff(ta))), float(np.median(np.diff(tb))))
    n = int(math.floor((hi - lo) / step + 1e-9)) + 1
    grid = lo + step * np.arange(n)
    return grid, _bin_means(ta, va, grid, step), _bin_means(tb, vb, grid, step)


def _lag_correlations(x, y, lags):
    """Pearson r of x(t) with y(t + lag) for each lag (samples), each over its overlap.

    Sums over the overlaps from one FFT cross-correlation and cumulative sums, so a few
    hundred surrogates over a thousand lags stay cheap."""
    from scipy.signal import correlate

    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    n = x.size
    lags = np.asarray(lags)
    sxy = correlate(y, x, mode="full", method="fft")[lags + n - 1]   # sum x[i] y[i + lag]
    cx, cxx = np.concatenate([[0.0], np.cumsum(x)]), np.concatenate([[0.0], np.cumsum(x * x)])
    cy, cyy = np.concatenate([[0.0], np.cumsum(y)]), np.concatenate([[0.0], np.cumsum(y * y)])
    pos = lags >= 0
    m = n - np.abs(lags)
    # x over [0, n - lag) and y over [lag, n) for lag >= 0; x over [-lag, n), y over
    # [0, n + lag) otherwise
    x0 = np.where(pos, 0, -lags)
    x1 = np.where(pos, n - lags, n)
    y0 = np.where(pos, lags, 0)
    y1 = np.where(pos, n, n + lags)
    sx, sxx = cx[x1] - cx[x0], cxx[x1] - cxx[x0]
    sy, syy = cy[y1] - cy[y0], cyy[y1] - cyy[y0]
    with np.errstate(invalid="ignore", divide="ignore"):
        num = sxy - sx * sy / m
        den = np.sqrt(np.maximum(sxx - sx * sx / m, 0.0) * np.maximum(syy - sy * sy / m, 0.0))
        r = np.where((m >= 4) & (den > 0), num / den, np.nan)
    return r


def phase_surrogates(y, n, rng):
    """``n`` series with the power spectrum of ``y`` (after removing its mean) and random
    Fourier phases, plus the mean: the null model of 'related only by chance' that keeps
    the autocorrelation. Shape (n, len(y))."""
    y = np.asarray(y, dtype=float)
    m = y.size
    spec = np.fft.rfft(y - y.mean())
    phases = rng.uniform(0.0, 2.0 * np.pi, size=(n, spec.size))
    phases[:, 0] = 0.0
    if m % 2 == 0:
        phases[:, -1] = 0.0                        # the Nyquist bin stays real
    return np.fft.irfft(np.abs(spec) * np.exp(1j * phases), n=m) + y.mean()


def lagged_correlation(a, b, max_lag=None, step=None, n_surrogates=199, method="phase",
                       seed=0, detrend=True):
    """Correlation of series ``a`` with series ``b`` shifted by a range of lags, and the
    significance of the strongest one.

    a, b : DataArrays on a time coordinate (any: ``time``, ``qfl_time``, a ridge's time)
        or (t, v) pairs; put on a common grid by :func:`common_grid` (``step``).
    max_lag : largest lag tried, s (default: a quarter of the overlap). A positive lag
        means ``b`` follows ``a``: r(lag) = corr(a(t), b(t + lag)).
    detrend : remove each series' least-squares line first (a common drift alone would
        otherwise correlate any two series).
    n_surrogates, method : the null distribution of max |r| over the lags, from
        ``n_surrogates`` phase-randomised (or shuffled, ``method="shuffle"``) copies of b.

    Returns a dict: ``lags`` (s) and ``r`` (arrays), ``best_lag`` (s), ``best_r`` (r with
    the largest |r|), ``p_value``, ``null_max`` (the surrogates' max |r|, array),
    ``threshold_95`` (its 95th percentile), ``n`` (grid samples), ``step`` (s).
    """
    from hpc_mca.analysis.spectra import _detrend

    grid, x, y = common_grid(a, b, step)
    dt = grid[1] - grid[0] if grid.size > 1 else 0.0
    for name, v in (("a", x), ("b", y)):
        if v.size and np.ptp(v) == 0.0:       # r is 0/0: say why instead of a NaN
            raise ValueError(f"series {name} is constant over the {v.size} common samples "
                             f"({v[0]:.4g}): no correlation to form")
    if detrend:
        x, y = _detrend(grid, x), _detrend(grid, y)
    n = grid.size
    if n < 16:
        raise ValueError(f"only {n} common samples; at least 16 are needed")
    k_max = int(round(max_lag / dt)) if max_lag is not None else n // 4
    k_max = max(0, min(k_max, n // 2))
    lags = np.arange(-k_max, k_max + 1)
    r = _lag_correlations(x, y, lags)
    best = int(np.nanargmax(np.abs(r)))
    rng = np.random.default_rng(seed)
    if method == "phase":
        surr = phase_surrogates(y, n_surrogates, rng)
    elif method == "shuffle":
        surr = np.array([rng.permutation(y) for _ in range(n_surrogates)])
    else:
        raise ValueError(f"method must be 'phase' or 'shuffle', not {method!r}")
    null = np.array([np.nanmax(np.abs(_lag_correlations(x, s, lags))) for s in surr])
    obs = abs(r[best])
    p = (1 + int(np.sum(null >= obs))) / (1 + n_surrogates)
    return {"lags": lags * dt, "r": r, "best_lag": float(lags[best] * dt),
            "best_r": float(r[best]), "p_value": float(p), "null_max": null,
            "threshold_95": float(np.percentile(null, 95)), "n": int(n), "step": float(dt)}
