"""Ridge, envelope and lagged-correlation machinery on synthetic signals with known answers.

* a chirp whose frequency follows c / (2 (H + δ(t))) for a known δ(t): the ridge follows it;
* an AM tone: the envelope follows the modulation, attenuated as the wavelet's frequency
  response predicts;
* a lagged copy of red noise is found at its lag and called significant; independent red
  noise is called significant no more often than the stated level (where the textbook
  Pearson test, which assumes independent samples, calls most such pairs related);
* a ring whose frequency follows a random layer thickness correlates with it at lag 0.
"""
import math

import numpy as np
import pytest

pytest.importorskip("pywt")
xr = pytest.importorskip("xarray")

from hpc_mca.analysis.ridge import (lagged_correlation, layer_frequency,  # noqa: E402
                                    phase_surrogates, ridge_envelope)
from hpc_mca.analysis.spectra import cwt_scalogram                      # noqa: E402

DT = 2e-13                      # s: sampling of a contact-spot record (~3 steps)
N = 40000                       # 8 ns
T = np.arange(N) * DT
B, C = 1.5, 1.0                 # the default wavelet cmor1.5-1.0
H, CS = 50e-9, 3217.9           # m, m/s: a 50 nm body, steel shear speed


def record(x):
    return xr.DataArray(x, dims="time", coords={"time": T}, attrs={"units": "m s-1"})


def interior(t, f_lo):
    """Three cone-of-influence widths (sqrt(B) C / f) away from both ends: where the
    transform sees no edge."""
    coi = math.sqrt(B) * C / f_lo
    return (t > t[0] + 3 * coi) & (t < t[-1] - 3 * coi)


def test_ridge_follows_a_layer_modulated_chirp():
    delta = 2.5e-9 * (1 - np.cos(2 * np.pi * T / 8e-9))        # 0 -> 5 nm -> 0
    f = layer_frequency(CS, H, delta, n=2)                      # 32.2 -> 29.3 GHz
    x = np.sin(2 * np.pi * np.cumsum(f) * DT)
    rid = ridge_envelope(cwt_scalogram(record(x), fmin=15e9, fmax=60e9), band=(20e9, 45e9))
    t, fr = rid.time.values, rid.frequency.values
    ok = np.isfinite(fr) & interior(t, 20e9)
    err = np.abs(fr[ok] / np.interp(t[ok], T, f) - 1)
    # 1 %: the log-frequency grid steps 1.5 % and the parabola refines the maximum to a
    # small part of that; the chirp's rate (10 % in 4 ns, ~100 periods) shifts a Morlet
    # ridge far less (measured: 0.42 %). A body of fixed height would be off by 9 %.
    assert err.max() < 0.01, err.max()
    assert np.max(np.abs(fr[ok] / (CS / (2 * H)) - 1)) > 0.05
    # the envelope of a unit chirp is 1 within the same 2 % (the ridge between grid rows)
    a = rid.amplitude.values[ok]
    assert np.all(np.abs(a - 1) < 0.025), (a.min(), a.max())


@pytest.mark.parametrize("fm", [1e9, 2.5e9])
def test_envelope_of_an_am_tone(fm):
    fc, m = 20e9, 0.5
    x = (1 + m * np.cos(2 * np.pi * fm * T)) * np.sin(2 * np.pi * fc * T)
    rid = ridge_envelope(cwt_scalogram(record(x), fmin=10e9, fmax=40e9), band=(15e9, 27e9))
    t, a = rid.time.values, rid.amplitude.values
    ok = np.isfinite(a) & interior(t, fc)
    # the sidebands fc +- fm pass the wavelet with its frequency response at the carrier's
    # scale, g = exp(-pi^2 B C^2 (fm/fc)^2): the envelope is 1 + m g cos(2 pi fm t)
    g = math.exp(-math.pi ** 2 * B * C ** 2 * (fm / fc) ** 2)
    want = 1 + m * g * np.cos(2 * np.pi * fm * t[ok])
    err = np.max(np.abs(a[ok] - want))
    # 2.5 % of the carrier: first order in the sidebands; the ridge leaving the carrier's
    # row by up to 1 % in frequency changes the amplitude by 1.1 % (measured)
    assert err < 0.025, err
    if fm > 2e9:               # g = 0.79 here: the unattenuated model is off by 11 %
        assert np.max(np.abs(a[ok] - (1 + m * np.cos(2 * np.pi * fm * t[ok])))) > 0.08


def ar1(n, phi, rng):
    """Red noise x_k = phi x_{k-1} + e_k (unit innovations): correlated over ~1/(1-phi)."""
    from scipy.signal import lfilter

    return lfilter([1.0], [1.0, -phi], rng.standard_normal(n))


def test_lagged_copy_is_found_and_significant():
    rng = np.random.default_rng(11)
    n, lag = 2000, 30
    t = np.arange(n) * 1e-11
    x = ar1(n + lag, 0.95, rng)
    a = x[lag:]
    b = x[:n] + 0.5 * rng.standard_normal(n)          # b(t) = a(t - lag) + noise
    res = lagged_correlation((t, a), (t, b), max_lag=100e-11, n_surrogates=199)
    # b follows a by 30 samples: r(lag) = corr(a(t), b(t + lag)) peaks at +30 samples
    assert res["best_lag"] == pytest.approx(lag * 1e-11, abs=1e-15)
    assert res["best_r"] > 0.9
    assert res["p_value"] == pytest.approx(1 / 200)   # no surrogate comes near
    assert res["threshold_95"] < 0.5


def test_independent_red_noise_is_rejected_at_the_stated_level():
    from scipy.stats import pearsonr

    rng = np.random.default_rng(5)
    n, trials, alpha = 1000, 40, 0.05
    t = np.arange(n) * 1.0
    hits = naive = 0
    for _ in range(trials):
        a, b = ar1(n, 0.98, rng), ar1(n, 0.98, rng)
        res = lagged_correlation((t, a), (t, b), max_lag=100.0, n_surrogates=99,
                                 seed=int(rng.integers(1 << 30)))
        hits += res["p_value"] < alpha
        naive += pearsonr(a, b).pvalue < alpha
    # a test right at its level calls 2 of 40 unrelated pairs related on average; 7 or
    # more happen with probability 0.3 % (binomial 40, 0.05)
    assert hits <= 6, hits
    # the textbook p-value (independent samples) calls most of them related: the
    # surrogates are what makes the statement true
    assert naive >= 20, naive


def test_phase_surrogates_keep_the_spectrum():
    rng = np.random.default_rng(2)
    y = ar1(512, 0.9, rng) + 3.0
    s = phase_surrogates(y, 5, rng)
    spec = np.abs(np.fft.rfft(y - y.mean()))
    for row in s:
        np.testing.assert_allclose(np.abs(np.fft.rfft(row - row.mean())), spec,
                                   rtol=1e-9, atol=1e-9 * spec.max())
        assert row.mean() == pytest.approx(y.mean())
        assert abs(np.corrcoef(row, y)[0, 1]) < 0.5      # but not the same series


def test_ring_frequency_follows_a_random_layer():
    """The use case: a ring at c/(2(H + δ)) with δ a random slow layer thickness, sampled
    every 50th record like the QFL: the ridge correlates with δ at r ~ -1, lag ~ 0."""
    rng = np.random.default_rng(8)
    from scipy.ndimage import gaussian_filter1d

    delta = 4e-9 * (0.5 + gaussian_filter1d(rng.standard_normal(N), 4000) * 20)
    delta = np.clip(delta, 0.0, 8e-9)
    f = layer_frequency(CS, H, delta, n=2)
    x = np.sin(2 * np.pi * np.cumsum(f) * DT) + 0.05 * rng.standard_normal(N)
    rid = ridge_envelope(cwt_scalogram(record(x), fmin=15e9, fmax=60e9), band=(20e9, 45e9))
    q = xr.DataArray(delta[::50], dims="qfl_time", coords={"qfl_time": T[::50]})
    res = lagged_correlation(rid.frequency, q, max_lag=1e-9, n_surrogates=199)
    assert res["best_r"] < -0.95, res["best_r"]
    # the ridge grid is 4 ps; the wavelet smooths over ~0.06 ns at 30 GHz: lag within 0.1 ns
    assert abs(res["best_lag"]) < 0.1e-9, res["best_lag"]
    assert res["p_value"] < 0.01


def test_constant_series_is_named_not_a_nan():
    # a quasi-fluid layer that no longer changes (the whole layer loose) leaves r = 0/0 at
    # every lag; the analysis must say so (the long runs' tables showed numpy's "All-NaN
    # slice encountered" instead)
    t = np.linspace(0.0, 1e-7, 400)
    a = (t, np.sin(2e8 * t))
    b = (t, np.full_like(t, 5.5e-9))
    with pytest.raises(ValueError, match="series b is constant"):
        lagged_correlation(a, b, n_surrogates=9)


def test_partner_smoothing_removes_the_washboard_keeps_the_modulation():
    # mu(t) of the friction scene: a slow fluctuation under a fast washboard line (2 GHz at
    # +-0.5). The correlations use its moving mean over 4 periods of the ridge frequency
    # (4 GHz: 1 ns = two washboard periods, which a boxcar removes exactly on a whole number
    # of samples); a 20 ns fluctuation loses 1 - sinc(1/20) ~ 0.4 % of its amplitude.
    from hpc_mca.analysis.layer import RIDGE_PERIODS, _moving_mean
    t = np.arange(0, 200e-9, 0.025e-9)
    slow = 0.05 * np.sin(2 * np.pi * t / 20e-9)
    fast = 0.5 * np.sin(2 * np.pi * 2e9 * t)
    _, m = _moving_mean((t, slow + fast), RIDGE_PERIODS / 4e9)
    core = slice(100, -100)
    assert np.max(np.abs(m[core] - slow[core])) < 0.01 * 0.05 + 1e-12  # 1 % of the slow part
