"""Open the outputs of a run directory as xarray objects (no MPI needed).

    >>> from hpc_mca.analysis import open_run
    >>> run = open_run("output/default")                        # doctest: +SKIP
    >>> run.sensors.vx.sel(sensor="probe").plot()               # doctest: +SKIP
    >>> run.sensors.qfl_thickness.plot()                        # on its own qfl_time axis

Time is simulated seconds (float), so records are selected, rolled and binned with
ordinary xarray calls::

    ds.sel(time=slice(1e-9, 2e-9))                   # a window
    ds.vx.rolling(time=64, center=True).mean()       # running mean over 64 samples
    resample_time(ds.vx, 1e-10)                      # means over 0.1 ns bins

(``Dataset.resample`` needs a datetime axis, which cannot hold the sub-nanosecond steps of a
contact spot; :func:`resample_time` is the equivalent on seconds.)
"""
import json
import os
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Run", "open_run", "open_sensors", "normalize_sensors", "resample_time",
           "sparse_series"]


@dataclass
class Run:
    """What a run directory holds.

    sensors : xarray.Dataset of the sensor records (time, sensor), or None
    summary : run statistics from ``summary.json`` (empty if the run has not finished)
    job_text : the job file the run used
    checkpoints : checkpoint files, oldest first
    """
    path: str
    sensors: object = None
    summary: dict = field(default_factory=dict)
    job_text: str = ""
    checkpoints: list = field(default_factory=list)


def normalize_sensors(ds):
    """A sensor Dataset in the format-2 layout, whichever format the file has.

    Format 1 had the names only in ``sensor_name`` and the QFL thickness on ``time`` (NaN
    between evaluations): the names become the ``sensor`` index coordinate and the QFL
    samples move to their own ``qfl_time`` coordinate.
    """
    if "sensor" in ds.dims and "sensor" not in ds.coords and "sensor_name" in ds:
        ds = ds.assign_coords(sensor=("sensor", [str(n) for n in ds.sensor_name.values]))
    if "qfl_thickness" in ds and ds["qfl_thickness"].dims == ("time",):
        q = ds["qfl_thickness"]
        ok = np.isfinite(q.values)
        attrs = dict(q.attrs)
        sparse = q.isel(time=np.flatnonzero(ok)).rename(time="qfl_time")
        ds = ds.drop_vars("qfl_thickness").assign(qfl_thickness=sparse.assign_attrs(attrs))
    return ds


def open_sensors(path):
    """``sensors.nc`` fully read into memory, in the format-2 layout."""
    import xarray as xr

    with xr.open_dataset(path) as ds:
        ds = ds.load()
    return normalize_sensors(ds)


def sparse_series(ds, name):
    """(t (s), values) of a time series of the sensor file, on whatever time coordinate it
    has, finite samples only (e.g. ``qfl_thickness`` on ``qfl_time``); None if absent."""
    if ds is None or name not in ds:
        return None
    da = ds[name]
    dim = da.dims[0]
    t = np.asarray(da[dim].values, dtype=float)
    v = np.asarray(da.values, dtype=float)
    ok = np.isfinite(v) & np.isfinite(t)
    return t[ok], v[ok]


def resample_time(obj, interval, dim="time"):
    """Means of ``obj`` (DataArray or Dataset) over bins of ``interval`` seconds along the
    float time coordinate ``dim``; the result is labelled with the bins' centres (s)."""
    t = np.asarray(obj[dim].values, dtype=float)
    if not interval > 0:
        raise ValueError("interval must be > 0 s")
    k = np.floor((t - t[0]) / interval).astype(np.int64)
    out = obj.groupby(obj[dim].copy(data=k)).mean(dim)
    centres = t[0] + (out[dim].values + 0.5) * interval
    return out.assign_coords({dim: centres})


def open_run(path):
    """Load a run directory written by ``hpc-mca run`` (sensors fully read into memory)."""
    run = Run(path=str(path))
    nc = os.path.join(path, "sensors.nc")
    if os.path.exists(nc):
        run.sensors = open_sensors(nc)
    summ = os.path.join(path, "summary.json")
    if os.path.exists(summ):
        with open(summ) as f:
            run.summary = json.load(f)
    job = os.path.join(path, "job.toml")
    if os.path.exists(job):
        with open(job) as f:
            run.job_text = f.read()
    elif run.sensors is not None:
        run.job_text = str(run.sensors.attrs.get("job_text", ""))
    ck = os.path.join(path, "checkpoints")
    if os.path.isdir(ck):
        run.checkpoints = sorted(os.path.join(ck, f) for f in os.listdir(ck)
                                 if f.startswith("ckpt_") and f.endswith(".h5"))
    return run
