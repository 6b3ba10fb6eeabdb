"""Spectral and friction analysis of sensor records (hpc_mca.analysis.spectra/friction/report).

Synthetic sensors.nc files in the layout of hpc_mca.io.sensors (written with SensorWriter,
friction series added with netCDF4) with known content: tones at known GHz frequencies plus
noise and a linear trend on a slightly uneven time step, a linear chirp, a friction
coefficient with a known mean after the running-in.
"""
import math
import os
from collections import namedtuple

import numpy as np
import pytest

pytest.importorskip("matplotlib")
pytest.importorskip("pywt")
netCDF4 = pytest.importorskip("netCDF4")

from hpc_mca.analysis import open_run                                      # noqa: E402
from hpc_mca.analysis.friction import (batch_means_stderr, friction_statistics,  # noqa: E402
                                      plot_friction)
from hpc_mca.analysis.report import analyze_run                            # noqa: E402
from hpc_mca.analysis.spectra import (GHZ, cwt_scalogram, detrend_window,  # noqa: E402
                                      expected_frequencies, find_peaks_labelled,
                                      job_parameters, plot_scalogram, plot_spectra,
                                      resample_uniform, scalogram_ridge, welch_psd)
from hpc_mca.io.sensors import SensorWriter                                # noqa: E402

FakeJob = namedtuple("FakeJob", "name text")
Sensor = namedtuple("Sensor", "name x y")

# A small contact-spot job: steel, lower body from y = -100 nm (grid below -20 nm, automata
# above) to the contact at y = 0, upper body up to 80 nm; top layer slides at V = 5 m/s.
FRICTION_JOB = """
[job]
name = "spot_test"

[time]
end = 2.0e-8
courant = 0.5

[[materials]]
name = "steel"
density = 7800.0
young = 210e9
poisson = 0.3

[[blocks]]
name = "lower_bulk"
kind = "grid"
material = "steel"
x = [0.0, 2.0e-7]
y = [-1.0e-7, -2.0e-8]
cell = 2.5e-9

[[blocks]]
name = "contact_zone"
kind = "mca"
material = "steel"
x = [0.0, 2.0e-7]
y = [-2.0e-8, 2.0e-8]
cell = 2.5e-9
contact = { y = 0.0, amplitude = 2.5e-9, wavelength = 2.5e-8, material = "steel", layer = 2 }

[[blocks]]
name = "upper_bulk"
kind = "grid"
material = "steel"
x = [0.0, 2.0e-7]
y = [2.0e-8, 8.0e-8]
cell = 2.5e-9

[[boundaries]]
side = "top"
type = "velocity"
vx = { type = "ramp", value = 5.0, rise = 1.0e-9 }

[[boundaries]]
side = "top"
type = "traction"
ty = -3.0e8
"""

# Hand-computed (plane strain, E = 210 GPa, nu = 0.3, rho = 7800 kg/m3):
#   c_p = sqrt(E (1-nu) / (rho (1+nu) (1-2nu))) = sqrt(1.47e11 / 4056) = 6020.18 m/s
#   c_s = sqrt(E / (2 rho (1+nu)))              = sqrt(210e9 / 20280) = 3217.92 m/s
#   H = 0 - (-100 nm) = 100 nm: c_p/2H = 30.1009 GHz, c_s/2H = 16.0896 GHz (x 2 for /H)
#   V / lambda_r = 5 m/s / 25 nm = 0.2 GHz; washboard V / d = 5 m/s / 2.5 nm = 2 GHz
EXPECTED_GHZ = {"c_p/2H": 30.1009, "c_p/H": 60.2018, "c_s/2H": 16.0896, "c_s/H": 32.1792,
                "V/lambda_r": 0.2, "2V/lambda_r": 0.4, "V/d": 2.0}

DT0 = 5.0e-13           # s: ~3 steps of a d = 2.5 nm steel lattice; fs ~ 2 THz
N = 16384               # samples: 8.2 ns
TONES = ((3.0e9, 1.0), (16.0896e9, 0.3), (30.1009e9, 0.5))   # (Hz, m/s) in v_x of "probe"


def uneven_times(n=N, dt0=DT0):
    """Sample times with a step drifting by 2 % over the record (as a Courant step does when
    the lattice deforms): treating it as uniform would shift a 30 GHz line by ~0.3 GHz."""
    k = np.arange(n)
    dt = dt0 * (1.0 + 0.02 * k / n)
    return np.concatenate([[dt0], dt0 + np.cumsum(dt[:-1])])


def write_sensors(path, t, values, names, job_text, extra=None):
    """sensors.nc with values (n, n_sensors, 4) and optional extra time series {name:
    (array, units)} appended with netCDF4 the way a friction run adds them."""
    sensors = [Sensor(nm, 1e-8 * i, -1e-8 * (i + 1)) for i, nm in enumerate(names)]
    w = SensorWriter(path, sensors, FakeJob("spot_test", job_text))
    w.append(t, np.arange(len(t)) * 3, values)
    w.close()
    if extra:
        with netCDF4.Dataset(path, "a") as ds:
            for key, (arr, units) in extra.items():
                v = ds.createVariable(key, "f8", ("time",), fill_value=np.nan)
                v.units = units
                v[:] = arr


def tone_record(t, rng, tones=TONES, trend=True):
    x = sum(a * np.sin(2 * np.pi * f * t + 0.7 * i) for i, (f, a) in enumerate(tones))
    if trend:
        x = x + 0.4 + 2.0 * (t / t[-1])             # mean and linear trend (drift of V)
    return x + 0.05 * rng.standard_normal(t.size)


def friction_series(t, rng):
    """mu = 0.6 falling to 0.3 over the running-in (first 25 % of the span), then 0.3 +
    0.05 sin (whole periods over the kept 70 %) + noise: mean after discard=0.3 is 0.3."""
    span = t[-1] - t[0]
    mu = 0.3 + 0.3 * np.clip(1 - (t - t[0]) / (0.25 * span), 0, 1)
    mu = mu + 0.05 * np.sin(2 * np.pi * 7 * (t - t[0] - 0.3 * span) / (0.7 * span))
    mu = mu + 0.01 * rng.standard_normal(t.size)
    fn = np.full(t.size, 6.0e1)                      # N/m: 0.3 GPa over 200 nm
    qfl = np.full(t.size, np.nan)
    qfl[::16] = 2.0e-9 + 0.2e-9 * np.sin(np.arange(qfl[::16].size) / 50.0)
    return mu, fn, qfl


@pytest.fixture(scope="module")
def friction_run(tmp_path_factory):
    rng = np.random.default_rng(1)
    d = tmp_path_factory.mktemp("spot")
    t = uneven_times()
    names = ["probe", "deep"]
    vals = np.empty((t.size, 2, 4))
    vals[:, 0, 0] = tone_record(t, rng)
    vals[:, 0, 1] = tone_record(t, rng, tones=((16.0896e9, 0.2),))
    vals[:, 0, 2] = 1e8 * tone_record(t, rng, tones=((30.1009e9, 1.0), (60.2018e9, 0.3)))
    vals[:, 0, 3] = 1e8 * tone_record(t, rng, tones=((30.1009e9, 1.0),))
    vals[:, 1] = 0.3 * vals[:, 0] + 0.01 * rng.standard_normal((t.size, 4))
    mu, fn, qfl = friction_series(t, rng)
    write_sensors(str(d / "sensors.nc"), t, vals, names, FRICTION_JOB,
                  extra={"friction_force": (mu * fn, "N m-1"), "normal_force": (fn, "N m-1"),
                         "friction_coefficient": (mu, "1"), "qfl_thickness": (qfl, "m")})
    return d


def test_expected_frequencies_hand_computed():
    exp = expected_frequencies(FRICTION_JOB)
    assert set(exp) == set(EXPECTED_GHZ)
    assert expected_frequencies(FakeJob("spot_test", FRICTION_JOB)) == exp
    for k, v in EXPECTED_GHZ.items():
        assert exp[k] / GHZ == pytest.approx(v, rel=2e-5), k
    p = job_parameters(FRICTION_JOB)
    assert p["H"] == pytest.approx(1.0e-7) and p["V"] == 5.0 and p["pressure"] == 3.0e8
    # without a contact table: the lowest block (80 nm) is the body, no roughness line
    plain = FRICTION_JOB.replace('contact = { y = 0.0, amplitude = 2.5e-9, wavelength = '
                                 '2.5e-8, material = "steel", layer = 2 }\n', "")
    exp2 = expected_frequencies(plain)
    assert exp2["c_p/2H"] / GHZ == pytest.approx(6020.183 / 1.6e-7 / 1e9, rel=1e-5)
    assert "V/lambda_r" not in exp2


def test_welch_peaks_at_tone_frequencies(friction_run):
    ds = open_run(str(friction_run)).sensors
    vx = ds.vx.sel(sensor="probe")
    psd = welch_psd(vx)
    res = psd.attrs["resolution"]
    # uniform step = median step; nperseg = a quarter of the record -> resolution =
    # fs / nperseg ~ 1 / (4096 x 0.505 ps) ~ 0.48 GHz
    assert psd.attrs["fs"] == pytest.approx(1 / np.median(np.diff(vx.time.values)))
    assert psd.attrs["nperseg"] == pytest.approx(N / 4, rel=0.01)
    assert res == pytest.approx(psd.attrs["fs"] / psd.attrs["nperseg"], rel=1e-12)
    peaks = find_peaks_labelled(psd, n=3)
    assert len(peaks) == 3
    # Tolerance = one Welch bin: a Hann-windowed tone peaks in the bin nearest its
    # frequency (error <= res/2) and the parabolic refinement only moves it within that
    # bin; the noise and the uneven-step interpolation add much less than a bin.
    found = sorted(f for f, _ in peaks)
    for (f_true, _), f in zip(sorted(TONES), found):
        assert abs(f - f_true) < res, (f / GHZ, f_true / GHZ)
    # strongest first: the 1 m/s tone at 3 GHz
    assert abs(peaks[0][0] - 3.0e9) < res
    # the mean and trend are gone: no leakage peak at the lowest bins dominates
    assert psd.sel(frequency=slice(0, 1.0e9)).max() < psd.sel(frequency=3e9, method="nearest")
    # one PSD per sensor for a 2-D input
    both = welch_psd(ds.vx)
    assert both.dims == ("sensor", "frequency") and list(both.sensor.values) == ["probe", "deep"]


def test_decimation_lowpass_prevents_aliasing():
    t = np.arange(20000) * DT0                       # fs = 2 THz
    x = np.sin(2 * np.pi * 20e9 * t) + 3.0 * np.sin(2 * np.pi * 330e9 * t)
    x = x + 1e-3 * np.random.default_rng(3).standard_normal(t.size)
    import xarray as xr
    da = xr.DataArray(x, dims="time", coords={"time": t})
    # fmax = 100 GHz: decimated to fs = 400 GHz; 330 GHz would alias to 70 GHz
    clean = welch_psd(da, fmax=100e9)
    raw = welch_psd(da, fmax=100e9, lowpass=False)
    assert clean.attrs["fs"] == pytest.approx(400e9)
    res = clean.attrs["resolution"]
    f_clean = [f for f, _ in find_peaks_labelled(clean, n=2)]
    f_raw = [f for f, _ in find_peaks_labelled(raw, n=2)]
    assert abs(f_clean[0] - 20e9) < res and len(f_clean) == 1
    assert any(abs(f - 70e9) < res for f in f_raw)
    # 8th-order Butterworth at 160 GHz, run forwards and backwards: 330 GHz is down by
    # (330/160)^32 ~ 1e10 in power
    at70 = dict(frequency=70e9, method="nearest")
    assert float(clean.sel(**at70)) < 1e-6 * float(raw.sel(**at70))
    # uniform resampling / detrending helpers
    u = resample_uniform(da, dt=4 * DT0)
    assert u.sizes["time"] == 5000 and np.allclose(np.diff(u.time.values), 4 * DT0)
    w = detrend_window(da + 5.0 + 1e12 * da.time)
    assert abs(float(w[0])) < 1e-9 and abs(float(w[-1])) < 1e-9


def test_scalogram_ridge_follows_chirp():
    from scipy.signal import chirp
    import xarray as xr

    t = uneven_times(12000)
    f0, f1 = 5e9, 60e9
    x = chirp(t - t[0], f0=f0, t1=t[-1] - t[0], f1=f1, method="linear") + 1e-3 * t / t[-1]
    da = xr.DataArray(x, dims="time", coords={"time": t}, name="vx",
                      attrs={"units": "m s-1"})
    scal = cwt_scalogram(da, fmin=2e9, fmax=120e9, n_frequencies=80)
    assert scal.dims == ("frequency", "time") and scal.sizes["time"] <= 2000
    ridge = scalogram_ridge(scal)
    ok = np.isfinite(ridge.values)                   # outside the cone of influence
    assert ok.mean() > 0.9
    tr = scal.time.values
    f_inst = f0 + (f1 - f0) * (tr - t[0]) / (t[-1] - t[0])
    rel = np.abs(ridge.values / f_inst - 1)
    # cmor1.5-1.0 has sigma_f / f = 1 / (pi sqrt(3)) = 18 %; the (parabola-refined) ridge of
    # a linear chirp follows f(t) to 3 % (1/6 of sigma_f) farther than twice the cone of
    # influence (1.22 periods) from the ends, and to 8 % right outside the cone, where the
    # record edge still pulls it.
    coi = scal.attrs["coi_factor"] / f_inst
    far = (tr - tr[0] > 2 * coi) & (tr[-1] - tr > 2 * coi)
    assert far.mean() > 0.9
    assert rel[far].max() < 0.03, rel[far].max()
    assert rel[ok].max() < 0.08, rel[ok].max()
    assert np.median(rel[far]) < 0.005
    ok = far
    # amplitude-normalised: a unit-amplitude chirp has ridge amplitude ~1
    amp = scal.max("frequency").values[ok]
    assert np.median(amp) == pytest.approx(1.0, abs=0.05)
    fig = plot_scalogram(scal, record=da, expected={"c_p/2H": 30e9})
    assert fig.axes[1].get_yscale() == "log"


def test_friction_statistics_known_mean(friction_run):
    ds = open_run(str(friction_run)).sensors
    st = friction_statistics(ds, discard=0.3)
    n = st["n_samples"]
    assert n == pytest.approx(0.7 * N, rel=0.01)
    # the kept part is 0.3 + whole periods of a sinusoid + noise of std 0.01
    assert st["mu_mean"] == pytest.approx(0.3, abs=4 * 0.01 / math.sqrt(n) + 2e-4)
    assert st["mu_std"] == pytest.approx(math.hypot(0.05 / math.sqrt(2), 0.01), rel=0.05)
    assert st["mu_max"] < 0.4 and st["mu_min"] > 0.2
    # 5.7 ns kept < 4 roughness periods (lambda_r / V = 5 ns): no error estimate
    assert st["n_batches"] < 4 and math.isnan(st["mu_stderr"])
    assert st["normal_force_mean"] == pytest.approx(60.0)
    assert st["friction_force_mean"] == pytest.approx(0.3 * 60.0, rel=2e-3)
    assert st["qfl_thickness_mean"] == pytest.approx(2.0e-9, rel=0.1)
    assert 0.05 < st["qfl_fraction"] < 0.08
    # ramp to 5 m/s over 1 ns: distance = V (T - rise/2)
    t_end = float(ds.time[-1])
    assert st["sliding_distance"] == pytest.approx(5.0 * (t_end - 0.5e-9), rel=1e-4)
    assert st["sliding_velocity"] == 5.0
    assert len(plot_friction(ds).axes) == 2


def test_batch_means_stderr_periodic_and_noise():
    # mu = 0.1 (1 + 0.5 sin(2 pi t / P)) + white noise of std 0.05 on the friction force:
    # batches of whole periods see only the noise, so SE = std(batch mean) / sqrt(nb) with
    # std(batch mean) = 0.05 / sqrt(samples per batch) (normal force fixed at 1)
    rng = np.random.default_rng(3)
    period = 2.5e-9
    t = np.arange(400_000) * 1e-13                      # 40 ns = 16 periods
    fn = np.ones(t.size)
    ft = 0.1 * (1 + 0.5 * np.sin(2 * np.pi * t / period)) + 0.05 * rng.standard_normal(t.size)
    se, nb = batch_means_stderr(t, ft, fn, period)
    assert nb == 16
    expect = 0.05 / math.sqrt(t.size / nb) / math.sqrt(nb)
    # sample std of 16 batch means: relative scatter 1/sqrt(2 (nb-1)) = 18 %; allow 3 sigma
    assert se == pytest.approx(expect, rel=0.55)
    # batches that cut the period leave the modulation in: the naive 10-batch error is larger
    se10, nb10 = batch_means_stderr(t[:-12_000], ft[:-12_000], fn[:-12_000], None)
    assert nb10 == 10 and se10 > 3 * expect
    # too short for 4 whole periods: no estimate
    assert math.isnan(batch_means_stderr(t[:80_000], ft[:80_000], fn[:80_000], period)[0])


def _not_blank(path):
    import matplotlib.image as mpimg

    img = mpimg.imread(path)[..., :3]
    non_white = (img < 0.95).any(axis=-1).mean()
    return img.std() > 0.05 and non_white > 0.03


def test_analyze_friction_run(friction_run, tmp_path):
    out = tmp_path / "report"
    paths = analyze_run(str(friction_run), str(out), dpi=72)
    names = {os.path.basename(p) for p in paths}
    assert {"psd_probe.png", "psd_deep.png", "scalogram_probe_vx.png", "friction.png",
            "psd_friction.png", "summary.csv", "summary.md"} <= names
    for p in paths:
        assert os.path.getsize(p) > 0
        if p.endswith(".png"):
            assert _not_blank(p), p
    import csv
    with open(out / "summary.csv") as fh:
        rows = list(csv.DictReader(fh))
    peak1 = [float(r["value"]) for r in rows if r["section"] == "peaks"
             and r["sensor"] == "probe" and r["quantity"] == "vx"
             and r["name"].endswith("_frequency")]
    assert len(peak1) == 3 and abs(peak1[0] - 3.0) < 0.5
    exp = {r["name"]: float(r["value"]) for r in rows if r["section"] == "expected"}
    assert exp["c_p/2H"] == pytest.approx(30.1009, rel=1e-5)
    fr = {r["name"]: float(r["value"]) for r in rows if r["section"] == "friction" and
          r["value"]}
    assert fr["mu_mean"] == pytest.approx(0.3, abs=1e-3)
    md = (out / "summary.md").read_text()
    assert "c_p/2H" in md and "mu_mean" in md and "| probe | vx |" in md


def test_analyze_plain_run(tmp_path):
    """A run without friction series nor contact table: spectra, scalogram, tables only."""
    rng = np.random.default_rng(2)
    t = np.arange(4096) * 2e-12
    vals = np.zeros((t.size, 1, 4))
    vals[:, 0, 0] = tone_record(t, rng, tones=((20e9, 1.0),))
    vals[:, 0, 1] = tone_record(t, rng, tones=((40e9, 1.0),))
    # stress_intensity stays 0 (constant record), pressure is all NaN (never sampled)
    vals[:, 0, 3] = np.nan
    job = FRICTION_JOB.split("[[boundaries]]")[0]
    write_sensors(str(tmp_path / "sensors.nc"), t, vals, ["surface"], job)
    paths = analyze_run(str(tmp_path), dpi=72)
    names = {os.path.basename(p) for p in paths}
    # a scalogram per recorded quantity that varies; the constant and the empty record
    # are noted, not drawn
    assert names == {"psd_surface.png", "scalogram_surface_vx.png",
                     "scalogram_surface_vy.png", "summary.csv", "summary.md"}
    assert all(os.path.dirname(p) == str(tmp_path / "analysis") for p in paths)
    assert _not_blank(str(tmp_path / "analysis" / "psd_surface.png"))
    md = (tmp_path / "analysis" / "summary.md").read_text()
    assert "Friction" not in md and "pressure" in md      # the NaN record is noted


def test_plot_spectra_axes():
    import xarray as xr
    t = np.arange(8192) * DT0
    da = xr.DataArray(np.sin(2 * np.pi * 30e9 * t), dims="time", coords={"time": t},
                      name="vx", attrs={"units": "m s-1"})
    fig = plot_spectra({"v_x": welch_psd(da)}, expected={"c_p/2H": 30.1e9})
    ax = fig.axes[0]
    assert ax.get_yscale() == "log" and ax.get_xlabel() == "frequency (GHz)"
    texts = [t.get_text() for t in ax.texts]
    assert any(s.startswith("30") for s in texts)          # peak label in GHz
    assert any("c_p/2H" in s for s in texts)               # expected line label


def _two_tone_run(path, a_slow, a_fast, mu):
    """A friction-like run whose probe v_x holds a 1 GHz tone (sliding band) of amplitude
    a_slow and a 16 GHz tone (elastic band) of amplitude a_fast, and a constant mu."""
    rng = np.random.default_rng(5)
    t = np.arange(2 ** 15) * 5e-13                       # 16 ns, fs = 2 THz
    vals = np.zeros((t.size, 1, 4))
    for c in range(4):
        vals[:, 0, c] = (a_slow * np.sin(2 * np.pi * 1e9 * t)
                         + a_fast * np.sin(2 * np.pi * 16e9 * t)
                         + 1e-3 * rng.standard_normal(t.size))
    fn = np.full(t.size, 50.0)
    write_sensors(str(path / "sensors.nc"), t, vals, ["probe"], FRICTION_JOB,
                  extra={"friction_force": (mu * fn, "N m-1"), "normal_force": (fn, "N m-1"),
                         "friction_coefficient": (np.full(t.size, mu), "1"),
                         "qfl_thickness": (np.full(t.size, 1e-9), "m")})


def test_compare_runs_band_split(tmp_path):
    from hpc_mca.analysis.compare import compare_runs

    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir()
    b.mkdir()
    _two_tone_run(a, 1.0, 1.0, 0.2)          # equal tones: half the power in each band
    _two_tone_run(b, 0.5, 1.0, 0.4)          # power ratio 1 : 4 -> 20 % sliding band
    paths = compare_runs([str(a), str(b)], str(tmp_path / "cmp"), labels=["A", "B"], dpi=60)
    assert {os.path.basename(p) for p in paths} == {"compare.png", "compare.csv",
                                                     "compare.md"}
    assert _not_blank(paths[0])
    import csv
    with open(tmp_path / "cmp" / "compare.csv") as fh:
        rows = {r["run"]: r for r in csv.DictReader(fh)}
    # Hann leakage and the 1e-3 noise move a few 1e-3 of the power across the 2 GHz edge
    assert float(rows["A"]["vx_sliding_band"]) == pytest.approx(0.5, abs=0.01)
    assert float(rows["B"]["vx_sliding_band"]) == pytest.approx(0.2, abs=0.01)
    assert float(rows["B"]["mu"]) == pytest.approx(0.4, rel=1e-9)
    assert rows["A"]["vx_peaks_GHz"].split()[0] in ("1.00", "16.00")
    # a sine of amplitude a has rms a / sqrt(2): B's 1 GHz tone (0.5) in the sliding decade,
    # its 16 GHz tone (1.0) in the body-mode decade; Hann leakage and noise < 1 %
    assert float(rows["B"]["vx_rms_0.3-3GHz"]) == pytest.approx(0.5 / np.sqrt(2), rel=0.01)
    assert float(rows["B"]["vx_rms_3-30GHz"]) == pytest.approx(1.0 / np.sqrt(2), rel=0.01)
    assert float(rows["B"]["vx_rms_300-infGHz"]) < 0.01


def test_compare_cli_needs_two_runs(tmp_path):
    from helpers import run_cli

    _two_tone_run(tmp_path, 1.0, 1.0, 0.2)
    res = run_cli(["compare", str(tmp_path)], cwd=tmp_path)
    assert res.returncode == 2 and "at least two" in res.stderr
    res = run_cli(["compare", str(tmp_path), str(tmp_path / "nope")], cwd=tmp_path)
    assert res.returncode == 2 and "nope" in res.stderr and res.stderr.count("\n") == 1
    res = run_cli(["compare", str(tmp_path), str(tmp_path), "--sensor", "x"], cwd=tmp_path)
    assert res.returncode == 2 and "no sensor named 'x'" in res.stderr
    assert not (tmp_path / "compare").exists()


def test_compare_until_uses_the_same_window(tmp_path):
    from hpc_mca.analysis.compare import compare_runs

    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir()
    b.mkdir()
    _two_tone_run(a, 1.0, 1.0, 0.2)
    _two_tone_run(b, 1.0, 1.0, 0.2)
    # run b's friction force doubles after 8 ns (mu 0.2 -> 0.4): over the window up to
    # 8 ns both runs give 0.2 exactly, over the whole record b gives 0.3 (discard 0)
    import netCDF4
    with netCDF4.Dataset(b / "sensors.nc", "a") as ds:
        t = ds["time"][:]
        ft = ds["friction_force"][:]
        ds["friction_force"][:] = np.where(t > 8e-9, 2.0 * ft, ft)
    import csv

    def mu(until):
        out = tmp_path / f"cmp{until}"
        compare_runs([str(a), str(b)], str(out), labels=["A", "B"], dpi=40, discard=0.0,
                     until=until)
        with open(out / "compare.csv") as fh:
            return {r["run"]: float(r["mu"]) for r in csv.DictReader(fh)}

    whole, window = mu(None), mu(8e-9)
    assert window["B"] == pytest.approx(0.2, rel=1e-9)
    assert whole["B"] == pytest.approx(0.3, rel=0.01)      # half the records after 8 ns
    with pytest.raises(ValueError, match="fewer than 16 records"):
        mu(1e-15)


# ----------------------------------------------------------------- summaries, units, CLI

def test_main_peak_is_the_spectrum_maximum():
    """A broad hump holds the maximum (15 GHz) and a narrow weaker line stands a decade
    above its surroundings (411 GHz): the main peak is the maximum, where the prominence
    ranking alone named 411 GHz."""
    import xarray as xr

    from hpc_mca.analysis.spectra import main_peak, summary_peaks

    f = np.arange(0, 1500e9, 1.33e9)
    p = 1e-9 * np.exp(-0.5 * ((f - 15e9) / 6e9) ** 2) + 1e-16
    p += 3e-11 * np.exp(-0.5 * ((f - 411e9) / 1.0e9) ** 2)
    psd = xr.DataArray(p, dims="frequency", coords={"frequency": f})
    assert find_peaks_labelled(psd, n=3)[0][0] == pytest.approx(411e9, rel=0.01)
    assert main_peak(psd)[0] == pytest.approx(15e9, rel=0.05)   # bin 1.33 GHz, refined
    peaks = summary_peaks(psd, n=3)
    assert peaks[0][0] == pytest.approx(15e9, rel=0.05)
    assert any(abs(fp - 411e9) < 2e9 for fp, _ in peaks[1:])


def test_units_are_chosen_from_the_data():
    from hpc_mca.analysis.units import pick_unit, scaled_record

    assert pick_unit(3e-9, "time") == ("ns", 1e-9)
    assert pick_unit(500e-9, "time") == ("ns", 1e-9)
    assert pick_unit(5.8e-5, "time") == ("µs", 1e-6)
    assert pick_unit(1e-7, "length") == ("nm", 1e-9)
    assert pick_unit(0.456, "length") == ("mm", 1e-3)
    assert pick_unit(8e9, "frequency") == ("GHz", 1e9)
    assert pick_unit(1.25e5, "frequency") == ("kHz", 1e3)
    v, u = scaled_record(np.array([1e8, 9e8]), "Pa")
    assert u == "MPa" and v[1] == pytest.approx(900.0)


def test_mu_axis_is_scaled_to_the_steady_part(friction_run):
    """A start-up spike (mu = 5 in the first 1 % of the record) must not stretch the axis:
    it is clipped and marked, and the axis spans the steady scatter."""
    from hpc_mca.analysis.friction import steady_limits

    t = np.linspace(0, 1, 1000)
    mu = 0.1 + 0.01 * np.sin(40 * t)
    mu[:10] = 5.0
    lo, hi = steady_limits(mu, t > 0.3)
    assert 0.07 < lo < 0.09 and 0.11 < hi < 0.2, (lo, hi)
    ds = open_run(friction_run).sensors.copy()
    mu = ds.friction_coefficient.values.copy()
    mu[:20] = 50.0
    ds["friction_coefficient"] = ds.friction_coefficient.copy(data=mu)
    fig = plot_friction(ds)
    ax = fig.axes[0]
    assert ax.get_ylim()[1] < 1.0
    assert any("clipped" in tx.get_text() for tx in ax.texts)
    assert "(s.d.)" in " ".join(t.get_text() for t in ax.get_legend().get_texts())
    assert fig.axes[-1].get_xlabel() == "time (ns)"


def test_analyze_needs_the_plot_extra(friction_run, tmp_path):
    """Without matplotlib: one line naming the extra, exit 2, nothing written."""
    import subprocess
    import sys

    out = tmp_path / "out"
    friction_run = str(friction_run)
    code = ("import sys; sys.modules['matplotlib'] = None; "
            "from hpc_mca.cli.main import main; "
            f"sys.exit(main(['{{cmd}}', {friction_run!r}, {friction_run!r}, '--out', "
            f"{str(out)!r}]))")
    for cmd in ("analyze", "compare", "plot"):
        c = code.replace("{cmd}", cmd)
        if cmd != "compare":                        # one run directory only
            c = c.replace(f"{friction_run!r}, {friction_run!r}", f"{friction_run!r}")
        res = subprocess.run([sys.executable, "-c", c], capture_output=True, text=True)
        assert res.returncode == 2, (cmd, res.stderr)
        lines = res.stderr.strip().splitlines()
        assert len(lines) == 1 and "pip install 'hpc_mca[plot]'" in lines[0], res.stderr
        assert lines[0].startswith(f"error: {cmd}: needs the plot extra")
        assert not out.exists()


def test_analyze_selection_and_bad_selection(friction_run, tmp_path):
    from hpc_mca.cli.main import main

    out = tmp_path / "sel"
    friction_run = str(friction_run)
    assert main(["analyze", friction_run, "--out", str(out), "--sensor", "probe",
                 "--quantity", "vx", "--surrogates", "19"]) == 0
    names = sorted(os.listdir(out))
    assert "scalogram_probe_vx.png" in names and "ridge_probe_vx.png" in names
    assert not any("vy" in n or "floor" in n for n in names if n.startswith("scalogram"))
    md = (out / "summary.md").read_text()
    assert "main: the maximum of the Welch spectrum" in md
    assert "| probe | vx | ridge frequency | QFL thickness |" in md
    bad = tmp_path / "bad"
    assert main(["analyze", friction_run, "--out", str(bad), "--sensor", "nope"]) == 2
    assert not bad.exists()


def test_compare_includes_stress_intensity(tmp_path):
    import csv

    from hpc_mca.analysis.compare import compare_runs

    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir()
    b.mkdir()
    _two_tone_run(a, 1.0, 0.1, 0.3)
    _two_tone_run(b, 0.1, 1.0, 0.1)
    compare_runs([str(a), str(b)], str(tmp_path / "cmp"))
    with open(tmp_path / "cmp" / "compare.csv") as f:
        rows = list(csv.DictReader(f))
    assert "stress_intensity_main_peak_GHz" in rows[0]
    assert rows[0]["run"] != rows[1]["run"]           # same job: told apart by directory
