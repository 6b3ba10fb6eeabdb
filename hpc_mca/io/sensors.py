"""Sensor records as a CF-style netCDF file that ``xarray.open_dataset`` opens.

Layout (format version 1; stable so that checkpointed runs can append later):

* dimensions ``time`` (unlimited) and ``sensor``;
* ``time(time)`` s, ``step(time)``; ``sensor_name(sensor)``, ``x(sensor)``, ``y(sensor)`` m;
* ``vx``, ``vy`` (m s-1), ``stress_intensity``, ``pressure`` (Pa), each (time, sensor);
* global attributes: job name, job file text, code version, format version.

Only one rank (rank 0) writes; hpc_mca.engine.recorder gathers the other ranks' samples.
"""
import datetime

import numpy as np

from hpc_mca import __version__

FORMAT_VERSION = 1
VARIABLES = {
    "vx": ("m s-1", "x component of velocity", "velocity_x"),
    "vy": ("m s-1", "y component of velocity", "velocity_y"),
    "stress_intensity": ("Pa", "stress intensity (von Mises equivalent stress)", None),
    "pressure": ("Pa", "pressure, minus the mean normal stress", None),
}


FRICTION_EXTRAS = (
    ("friction_force", "N m-1", "tangential force of the contact layer on the upper body"),
    ("normal_force", "N m-1", "normal force of the contact layer on the upper body"),
    ("friction_coefficient", "1", "friction_force / normal_force"),
    ("links_broken", "1", "links between automata broken since the start of the run"),
    ("links_welded", "1", "links between automata formed (welded) since the start of the run"),
    ("qfl_thickness", "m", "thickness of the quasi-fluid layer (automata bonded to "
                           "neither body), NaN where not evaluated"),
)


class SensorWriter:
    """Appends samples to ``path``; call :meth:`append` with batches, then :meth:`close`.

    extras : (name, units, long_name) of per-scene time series (dim ``time`` only), e.g.
    :data:`FRICTION_EXTRAS`.
    """

    def __init__(self, path, sensors, job, extras=()):
        import netCDF4

        self.ds = netCDF4.Dataset(path, "w", format="NETCDF4")
        ds = self.ds
        ds.Conventions = "CF-1.8"
        ds.title = f"hpc_mca sensor records of job {job.name}"
        ds.source = f"hpc_mca {__version__}"
        ds.format_version = FORMAT_VERSION
        ds.job_name = job.name
        ds.job_text = job.text
        ds.history = f"created {datetime.datetime.now(datetime.timezone.utc).isoformat()}"
        ds.createDimension("time", None)
        ds.createDimension("sensor", len(sensors))
        t = ds.createVariable("time", "f8", ("time",), chunksizes=(4096,))
        t.units = "s"
        t.standard_name = "time"
        t.long_name = "simulated time"
        st = ds.createVariable("step", "i8", ("time",), chunksizes=(4096,))
        st.long_name = "time step index"
        name = ds.createVariable("sensor_name", str, ("sensor",))
        name.long_name = "sensor name"
        for s, sen in enumerate(sensors):
            name[s] = sen.name
        for coord, vals in (("x", [s.x for s in sensors]), ("y", [s.y for s in sensors])):
            v = ds.createVariable(coord, "f8", ("sensor",))
            v.units = "m"
            v.long_name = f"reference {coord} position of the sensor"
            v[:] = np.array(vals, dtype=float)
        for key, (units, long_name, std) in VARIABLES.items():
            v = ds.createVariable(key, "f8", ("time", "sensor"), fill_value=np.nan,
                                  chunksizes=(4096, max(len(sensors), 1)))
            v.units = units
            v.long_name = long_name
            v.coordinates = "x y sensor_name"
            if std:
                v.standard_name = std
        self.extras = tuple(extras)
        for name, units, long_name in self.extras:
            v = ds.createVariable(name, "f8", ("time",), fill_value=np.nan,
                                  chunksizes=(4096,))
            v.units = units
            v.long_name = long_name
        self.n = 0

    @classmethod
    def resume(cls, path, sensors, job, n_records, extras=()):
        """Continue ``path`` after a restart: keep exactly its first ``n_records`` samples.

        Samples written after the checkpoint by the interrupted run are dropped (the file
        is rewritten through a temporary name and renamed), so the continued record has
        no gap and no duplicate. A missing file is started afresh (n_records must be 0).
        """
        import os

        import netCDF4

        old = None
        if os.path.exists(path):
            with netCDF4.Dataset(path, "r") as ds:
                have = ds.dimensions["time"].size
                if have < n_records:
                    raise OSError(f"{path} holds {have} samples, the checkpoint expects "
                                  f"{n_records}")
                old = (ds["time"][:n_records].data.copy(), ds["step"][:n_records].data.copy(),
                       np.stack([ds[k][:n_records, :].data for k in VARIABLES], axis=-1),
                       np.stack([ds[e[0]][:n_records].data if e[0] in ds.variables
                                 else np.full(n_records, np.nan) for e in extras], axis=-1)
                       if extras else None)
        elif n_records:
            raise OSError(f"{path} is missing; the checkpoint expects {n_records} samples")
        tmp = path + ".resume-tmp"
        w = cls(tmp, sensors, job, extras)
        if old is not None:
            w.append(*old)
        w.close()
        os.replace(tmp, path)
        w.ds = netCDF4.Dataset(path, "a")
        w.n = n_records
        return w

    def append(self, times, steps, values, extra_values=None):
        """times (m,), steps (m,), values (m, n_sensors, 4) in the order of VARIABLES,
        extra_values (m, n_extras) in the order of ``extras``."""
        m = len(times)
        if m == 0:
            return
        ds = self.ds
        sl = slice(self.n, self.n + m)
        ds["time"][sl] = np.asarray(times)
        ds["step"][sl] = np.asarray(steps)
        for q, key in enumerate(VARIABLES):
            ds[key][sl, :] = values[:, :, q]
        if self.extras and extra_values is not None:
            for q, (name, _, _) in enumerate(self.extras):
                ds[name][sl] = extra_values[:, q]
        self.n += m
        ds.sync()

    def close(self):
        self.ds.close()
