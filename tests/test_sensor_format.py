"""sensors.nc as users open it (format 2), its restart and its behaviour on a full disk.

xarray: sensor names as the index of the ``sensor`` dimension, the QFL thickness on its own
time coordinate, rolling and binning along float seconds, CF attributes (cf_xarray).
SensorWriter.resume: sensors matched by name, missing values for a sensor added on restart,
a format-1 file continued as format 2. Failed writes: OutputError (an OSError, one line with
the file and the errno) and a file that resume cuts back and continues; the same for
snapshots (nothing half written).
"""
import errno
import os
import subprocess
from collections import namedtuple

import numpy as np
import pytest

netCDF4 = pytest.importorskip("netCDF4")
xr = pytest.importorskip("xarray")

from hpc_mca.analysis.run import open_run, open_sensors, resample_time  # noqa: E402
from hpc_mca.io import OutputError                                       # noqa: E402
from hpc_mca.io.sensors import FRICTION_EXTRAS, VARIABLES, SensorWriter  # noqa: E402

Sensor = namedtuple("Sensor", "name x y")
Job = namedtuple("Job", "name text")
JOB = Job("fmt", "[job]\nname = 'fmt'\n")
SENSORS = [Sensor("probe", 1e-8, 2e-8), Sensor("upper", 1e-8, 8e-8)]
QFL = [e[0] for e in FRICTION_EXTRAS].index("qfl_thickness")


def batch(k0, m, n_sensors=2, sensor_base=None):
    """m samples from sample k0 on: time k * 1e-12 s, step 2 k; sensor s, quantity q holds
    1000 (s + 1) + 10 q + k * 1e-6 (each sensor's values its own, so a copy would show);
    extras: column e = e + k, QFL only at every 50th sample (NaN elsewhere)."""
    k = np.arange(k0, k0 + m)
    base = sensor_base if sensor_base is not None else np.arange(n_sensors)
    vals = (1000.0 * (np.asarray(base)[None, :, None] + 1)
            + 10.0 * np.arange(4)[None, None, :] + 1e-6 * k[:, None, None])
    extra = np.arange(len(FRICTION_EXTRAS))[None, :] + k[:, None] * 1.0
    extra[k % 50 != 0, QFL] = np.nan
    return k * 1e-12, 2 * k, vals, extra


def write(path, n=300, sensors=SENSORS):
    w = SensorWriter(str(path), sensors, JOB, FRICTION_EXTRAS)
    for k0 in range(0, n, 100):
        w.append(*batch(k0, min(100, n - k0), len(sensors)))
    w.close()
    return w


def test_names_index_the_sensor_dimension_and_qfl_has_its_own_time(tmp_path):
    write(tmp_path / "sensors.nc")
    with xr.open_dataset(tmp_path / "sensors.nc") as ds:       # plain xarray, no helper
        probe = ds.vx.sel(sensor="probe").values
        assert probe.shape == (300,) and probe[0] == 1000.0
        assert ds.vx.sel(sensor="upper").values[0] == 2000.0
        q = ds.qfl_thickness
        # the QFL is on qfl_time, holding the 6 evaluated samples only (no NaN padding)
        assert q.dims == ("qfl_time",)
        np.testing.assert_array_equal(ds.qfl_time.values, np.arange(0, 300, 50) * 1e-12)
        np.testing.assert_array_equal(q.values, QFL + np.arange(0, 300, 50))
        assert q.attrs["units"] == "m"
        # the dense extras stay on time
        assert ds.friction_force.dims == ("time",) and ds.friction_force.values[7] == 7.0


def test_plot_rolling_and_binning_work_on_seconds(tmp_path):
    pytest.importorskip("matplotlib")
    import matplotlib
    matplotlib.use("Agg")

    write(tmp_path / "sensors.nc")
    ds = open_sensors(tmp_path / "sensors.nc")
    line = ds.qfl_thickness.plot()[0]                   # x = qfl_time, no NaN gaps
    assert np.isfinite(line.get_ydata()).all() and len(line.get_xdata()) == 6
    roll = ds.friction_force.rolling(time=10, center=True).mean()
    assert roll.values[5] == pytest.approx(np.mean(np.arange(10)) + 0.0)
    binned = resample_time(ds.friction_force, 50e-12)   # 50 samples per bin
    assert binned.sizes["time"] == 6
    assert binned.values[0] == pytest.approx(np.mean(np.arange(50)))
    assert binned.time.values[0] == pytest.approx(25e-12)


def test_cf_attributes(tmp_path):
    cf_xarray = pytest.importorskip("cf_xarray")         # noqa: F841 (registers ds.cf)

    write(tmp_path / "sensors.nc")
    with xr.open_dataset(tmp_path / "sensors.nc") as ds:
        assert ds.attrs["Conventions"] == "CF-1.8"
        # both time coordinates are recognised as the T axis, by axis and standard_name
        assert set(ds.cf.axes["T"]) == {"time", "qfl_time"}
        assert set(ds.cf.standard_names["time"]) == {"time", "qfl_time"}
        assert ds.cf["velocity_x"].name == "vx" and ds.cf["velocity_y"].name == "vy"
        # every data variable and coordinate says what it is and in which unit
        for name in list(ds.data_vars) + ["time", "qfl_time", "x", "y"]:
            attrs = ds[name].attrs
            assert attrs.get("long_name"), name
            assert "units" in attrs, name
        for name in VARIABLES:
            assert ds[name].encoding["_FillValue"] != ds[name].encoding["_FillValue"]  # NaN
            assert {"x", "y", "sensor"} <= set(ds[name].coords)     # positions attached


def test_resume_matches_sensors_by_name(tmp_path):
    path = tmp_path / "sensors.nc"
    write(path, n=300)
    # restart at sample 200 with the sensors reordered and one added ("new")
    new = [Sensor("new", 5e-8, 5e-8), Sensor("probe", 1e-8, 2e-8)]
    w = SensorWriter.resume(str(path), new, JOB, 200, FRICTION_EXTRAS)
    assert w.n == 200
    t, st, vals, extra = batch(200, 50, 2, sensor_base=[7, 0])   # 'new' writes 8000 + ...
    w.append(t, st, vals, extra)
    w.close()
    ds = open_sensors(path)
    assert list(ds.sensor.values) == ["probe", "upper", "new"]
    assert ds.sizes["time"] == 250
    new_vx = ds.vx.sel(sensor="new").values
    # missing (NaN, the _FillValue) up to the restart sample, never a copy of 'probe'
    assert np.isnan(new_vx[:200]).all()
    assert new_vx[200] == pytest.approx(8000.0 + 200e-6)
    # 'probe' continues its own record across the restart
    pv = ds.vx.sel(sensor="probe").values
    np.testing.assert_allclose(pv, 1000.0 + 1e-6 * np.arange(250))
    # 'upper' left the job: its record is kept, then missing
    uv = ds.vx.sel(sensor="upper").values
    np.testing.assert_allclose(uv[:200], 2000.0 + 1e-6 * np.arange(200))
    assert np.isnan(uv[200:]).all()
    # the QFL samples the interrupted run wrote after sample 200 (k = 200, 250) are cut
    # back, the continued run's one (k = 200) is written again once
    np.testing.assert_array_equal(ds.qfl_time.values / 1e-12, [0, 50, 100, 150, 200])
    assert ds.x.sel(sensor="new").item() == 5e-8


def test_format_1_file_is_read_and_continued(tmp_path):
    """A file of the previous layout (names in sensor_name only, QFL NaN-padded on time)
    opens in the new layout and is continued as format 2."""
    path = tmp_path / "sensors.nc"
    t, st, vals, extra = batch(0, 120)
    with netCDF4.Dataset(path, "w") as ds:
        ds.format_version = 1
        ds.job_name = "old"
        ds.createDimension("time", None)
        ds.createDimension("sensor", 2)
        ds.createVariable("time", "f8", ("time",))[:] = t
        ds.createVariable("step", "i8", ("time",))[:] = st
        nm = ds.createVariable("sensor_name", str, ("sensor",))
        for s, sen in enumerate(SENSORS):
            nm[s] = sen.name
        ds.createVariable("x", "f8", ("sensor",))[:] = [s.x for s in SENSORS]
        ds.createVariable("y", "f8", ("sensor",))[:] = [s.y for s in SENSORS]
        for q, key in enumerate(VARIABLES):
            ds.createVariable(key, "f8", ("time", "sensor"), fill_value=np.nan)[:] = \
                vals[:, :, q]
        for e, (name, units, _) in enumerate(FRICTION_EXTRAS):
            v = ds.createVariable(name, "f8", ("time",), fill_value=np.nan)
            v.units = units
            v[:] = extra[:, e]
    run = open_run(str(tmp_path))
    assert run.sensors.vx.sel(sensor="upper").values[0] == 2000.0
    assert run.sensors.qfl_thickness.dims == ("qfl_time",)
    np.testing.assert_array_equal(run.sensors.qfl_time.values / 1e-12, [0, 50, 100])
    w = SensorWriter.resume(str(path), SENSORS, JOB, 100, FRICTION_EXTRAS)
    w.append(*batch(100, 10))
    w.close()
    ds = open_sensors(path)
    assert ds.attrs["format_version"] == 2 and ds.sizes["time"] == 110
    np.testing.assert_array_equal(ds.qfl_time.values / 1e-12, [0, 50, 100])


def _one_line(exc, path, code):
    msg = str(exc)
    assert "\n" not in msg and str(path) in msg and f"errno {code}" in msg, msg
    assert isinstance(exc, OSError) and exc.errno == code


def test_write_failure_is_a_clean_error_and_resumable(tmp_path, monkeypatch):
    path = tmp_path / "sensors.nc"
    w = SensorWriter(str(path), SENSORS, JOB, FRICTION_EXTRAS)
    w.append(*batch(0, 100))
    real_sync = netCDF4.Dataset.sync

    def full_disk(self):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(netCDF4.Dataset, "sync", full_disk)
    with pytest.raises(OutputError) as info:
        w.append(*batch(100, 100))
    _one_line(info.value, path, errno.ENOSPC)
    assert "ENOSPC" in str(info.value) and "keeps its first 100 samples" in str(info.value)
    assert w.n == 100
    monkeypatch.setattr(netCDF4.Dataset, "sync", real_sync)
    try:
        w.close()
    except OutputError:
        pass
    # after space is freed: the engine restarts from its checkpoint (here: at sample 100)
    w = SensorWriter.resume(str(path), SENSORS, JOB, 100, FRICTION_EXTRAS)
    w.append(*batch(100, 100))
    w.close()
    ds = open_sensors(path)
    np.testing.assert_allclose(ds.vx.sel(sensor="probe").values, 1000 + 1e-6 * np.arange(200))


@pytest.fixture
def tiny_fs(tmp_path):
    """A 2 MB tmpfs (root only; skipped where mounting is not allowed)."""
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    res = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(mnt)],
                         capture_output=True)
    if res.returncode != 0:
        pytest.skip("cannot mount a tmpfs here: " + res.stderr.decode().strip())
    yield mnt
    subprocess.run(["umount", "-l", str(mnt)], check=False)   # lazily: HDF5 may hold it


def test_full_disk_for_real(tiny_fs, tmp_path):
    """A real ENOSPC from a full file system: one-line error, and the file left behind is
    one that resume cuts back and continues (once moved where there is space)."""
    path = tiny_fs / "sensors.nc"
    w = SensorWriter(str(path), SENSORS, JOB, FRICTION_EXTRAS)
    with pytest.raises(OutputError) as info:
        for k0 in range(0, 10 ** 6, 500):
            w.append(*batch(k0, 500))
    _one_line(info.value, path, errno.ENOSPC)
    kept = w.n
    assert kept > 0
    try:
        w.close()
    except OutputError:
        pass
    moved = tmp_path / "sensors.nc"
    moved.write_bytes(path.read_bytes())
    w = SensorWriter.resume(str(moved), SENSORS, JOB, kept, FRICTION_EXTRAS)
    w.append(*batch(kept, 10))
    w.close()
    ds = open_sensors(moved)
    assert ds.sizes["time"] == kept + 10
    np.testing.assert_allclose(ds.vx.sel(sensor="upper").values,
                               2000 + 1e-6 * np.arange(kept + 10))


def _snapshot_inputs():
    from hpc_mca.grid import layout as L
    from hpc_mca.grid.part import PartGeometry

    g = PartGeometry(index=0, x0=0.0, y0=0.0, h=1e-3, nxz=4, ny=2, periodic=False,
                     zone_material=np.zeros((4, 2), np.int32))
    nodes = np.zeros((5, 3, L.NODE_NF))
    zones = np.zeros((4, 2, L.ZONE_NF))
    return {"part0_nodes": nodes, "part0_zones": zones}, \
        {"time": 1e-6, "step": 7, "job_name": "snap", "geoms": [g]}


def test_snapshot_write_failure_leaves_nothing_half_written(tmp_path, monkeypatch):
    import hpc_mca.io.vtkhdf as vtkhdf
    from hpc_mca.io.snapshots import snapshot_path, write_snapshot

    state, meta = _snapshot_inputs()
    first = snapshot_path(str(tmp_path), 7)
    write_snapshot(first, state, meta)
    before = sorted(os.listdir(tmp_path / "snapshots"))
    assert before == ["snap_000000007.nc", "snap_000000007.vtkhdf"]

    def full_disk(path, blocks, attrs=None):
        raise OSError(errno.ENOSPC, "No space left on device", path)

    monkeypatch.setattr(vtkhdf, "write_vtkhdf", full_disk)
    meta["step"] = 8
    with pytest.raises(OutputError) as info:
        write_snapshot(snapshot_path(str(tmp_path), 8), state, meta)
    _one_line(info.value, snapshot_path(str(tmp_path), 8)[:-3] + ".vtkhdf", errno.ENOSPC)
    # neither file of the failed snapshot (nor a temporary) is left; the earlier one stays
    assert sorted(os.listdir(tmp_path / "snapshots")) == before
