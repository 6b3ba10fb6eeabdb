"""Open the outputs of a run directory as xarray objects (no MPI needed).

    >>> from hpc_mca.analysis import open_run
    >>> run = open_run("output/lamb_grid")          # doctest: +SKIP
    >>> run.sensors.vy.sel(sensor=0).plot()           # doctest: +SKIP
"""
import json
import os
from dataclasses import dataclass, field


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


def open_run(path):
    """Load a run directory written by ``hpc-mca run`` (sensors fully read into memory)."""
    import xarray as xr

    run = Run(path=str(path))
    nc = os.path.join(path, "sensors.nc")
    if os.path.exists(nc):
        with xr.open_dataset(nc) as ds:
            ds = ds.load()
        names = [str(n) for n in ds.sensor_name.values]
        run.sensors = ds.assign_coords(sensor=("sensor", names))
    summ = os.path.join(path, "summary.json")
    if os.path.exists(summ):
        with open(summ) as f:
            run.summary = json.load(f)
    job = os.path.join(path, "job.toml")
    if os.path.exists(job):
        with open(job) as f:
            run.job_text = f.read()
    ck = os.path.join(path, "checkpoints")
    if os.path.isdir(ck):
        run.checkpoints = sorted(os.path.join(ck, f) for f in os.listdir(ck)
                                 if f.startswith("ckpt_") and f.endswith(".h5"))
    return run
