"""Sensor records as a CF-style netCDF file that ``xarray.open_dataset`` opens.

Layout (format version 2):

* dimensions ``time`` (unlimited), ``sensor``, and one unlimited time dimension per group
  of quantities sampled less often than every record (``qfl_time`` for the quasi-fluid
  layer thickness, evaluated every 50th sample);
* ``time(time)`` s, ``step(time)``;
* ``sensor(sensor)``: the sensor names, the index coordinate of the ``sensor`` dimension
  (``ds.vx.sel(sensor="probe")``); ``x(sensor)``, ``y(sensor)`` m (reference position);
  ``sensor_name(sensor)``: the same names under their format-1 variable name;
* ``vx``, ``vy`` (m s-1), ``stress_intensity``, ``pressure`` (Pa), each (time, sensor),
  ``_FillValue`` NaN (missing: e.g. a sensor added on restart, before the restart);
* per-scene series on ``time`` (:data:`FRICTION_EXTRAS`: forces, friction coefficient,
  link counts) and the sparse ones on their own coordinate (``qfl_thickness(qfl_time)``);
* global attributes: job name, job file text, code version, format version, history.

Format 1 (before this release) had no ``sensor`` coordinate variable and stored the QFL
thickness on ``time``, NaN between evaluations; :func:`hpc_mca.analysis.open_run` reads
both, and :meth:`SensorWriter.resume` continues a format-1 file as format 2.

Only one rank (rank 0) writes; hpc_mca.engine.recorder gathers the other ranks' samples.
A failed write raises :class:`hpc_mca.io.OutputError` and leaves a file that
:meth:`SensorWriter.resume` can cut back to a checkpoint's sample count.
"""
import datetime
import os

import numpy as np

from hpc_mca import __version__
from hpc_mca.io.errors import OutputError, output_error

FORMAT_VERSION = 2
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
                           "neither body)"),
)

VELOCITY_TIME = ("velocity_time", "s",
                 "time the velocities vx, vy of this sample belong to: the leapfrog half step "
                 "time - dt/2 of the step dt that ends at time (stresses and pressure belong "
                 "to time)")
"""Recorded with every sample of every run (an extra on ``time``)."""

SPARSE_EXTRAS = {"qfl_thickness": "qfl_time"}
"""Extras evaluated at some samples only (NaN at the others in :meth:`SensorWriter.append`):
name -> the time coordinate (and dimension) they are written on."""

_CHUNK = 4096


def _sensor_names(ds):
    """Sensor names of an open netCDF4 Dataset of format 1 or 2."""
    var = ds.variables.get("sensor")
    if var is None or var.dtype is not str:
        var = ds.variables["sensor_name"]
    return [str(v) for v in var[:]]


class SensorWriter:
    """Appends samples to ``path``; call :meth:`append` with batches, then :meth:`close`.

    sensors : objects with ``name``, ``x``, ``y`` (m), in the order of the values given to
        :meth:`append`
    job : object with ``name`` and ``text`` (the job file)
    extras : (name, units, long_name) of per-scene time series (dim ``time`` only), e.g.
        :data:`FRICTION_EXTRAS`
    sparse : {extra name: time coordinate name} of the extras sampled less often
        (default :data:`SPARSE_EXTRAS`): written at the samples where they are finite, on
        their own time coordinate
    """

    def __init__(self, path, sensors, job, extras=(), sparse=None, _positions=None):
        import netCDF4

        self.path = os.fspath(path)
        self.extras = tuple(extras)
        sparse = SPARSE_EXTRAS if sparse is None else dict(sparse)
        self.sparse = {name: sparse[name] for name, _, _ in self.extras if name in sparse}
        names = [s.name for s in sensors]
        if len(set(names)) != len(names):
            raise ValueError(f"sensor names must be unique, got {names}")
        # file columns: the given sensors first; _positions (resume) may add more
        file_sensors = list(_positions) if _positions is not None else \
            [(s.name, float(s.x), float(s.y)) for s in sensors]
        file_names = [n for n, _, _ in file_sensors]
        self.columns = np.array([file_names.index(n) for n in names], dtype=np.int64)
        self.n_file_sensors = len(file_sensors)
        self.n = 0
        self.n_sparse = {dim: 0 for dim in self.sparse.values()}
        try:
            self.ds = netCDF4.Dataset(self.path, "w", format="NETCDF4")
            self._define(job, file_sensors)
            self.ds.sync()
        except (OSError, RuntimeError) as exc:
            self._abandon()
            raise output_error(exc, self.path, "create the sensor file") from None

    def _define(self, job, file_sensors):
        ds = self.ds
        ds.Conventions = "CF-1.8"
        ds.title = f"hpc_mca sensor records of job {job.name}"
        ds.source = f"hpc_mca {__version__}"
        ds.format_version = FORMAT_VERSION
        ds.job_name = job.name
        ds.job_text = job.text
        ds.history = f"created {datetime.datetime.now(datetime.timezone.utc).isoformat()}"
        ds.createDimension("time", None)
        ds.createDimension("sensor", len(file_sensors))
        self._time_variables("time", "step", "simulated time")
        for dim in dict.fromkeys(self.sparse.values()):
            ds.createDimension(dim, None)
            self._time_variables(dim, dim.replace("_time", "") + "_step",
                                 "simulated time of the samples of "
                                 + ", ".join(n for n, d in self.sparse.items() if d == dim))
        for var_name in ("sensor", "sensor_name"):
            v = ds.createVariable(var_name, str, ("sensor",))
            v.long_name = "sensor name"
            for s, (name, _, _) in enumerate(file_sensors):
                v[s] = name
        ds["sensor_name"].comment = "the sensor coordinate under its format-1 name"
        for k, coord in enumerate(("x", "y")):
            v = ds.createVariable(coord, "f8", ("sensor",))
            v.units = "m"
            v.long_name = f"reference {coord} position of the sensor"
            v[:] = np.array([s[1 + k] for s in file_sensors], dtype=float)
        for key, (units, long_name, std) in VARIABLES.items():
            v = ds.createVariable(key, "f8", ("time", "sensor"), fill_value=np.nan,
                                  chunksizes=(_CHUNK, max(len(file_sensors), 1)))
            v.units = units
            v.long_name = long_name
            v.coordinates = "x y sensor_name"
            if key in ("vx", "vy"):
                v.comment = ("leapfrog half-step values: they belong to velocity_time "
                             "(time - dt/2), not to time")
            if std:
                v.standard_name = std
        for name, units, long_name in self.extras:
            dim = self.sparse.get(name, "time")
            v = ds.createVariable(name, "f8", (dim,), fill_value=np.nan, chunksizes=(_CHUNK,))
            v.units = units
            v.long_name = long_name

    def _time_variables(self, dim, step_name, long_name):
        t = self.ds.createVariable(dim, "f8", (dim,), chunksizes=(_CHUNK,))
        t.units = "s"
        t.standard_name = "time"
        t.axis = "T"
        t.long_name = long_name
        st = self.ds.createVariable(step_name, "i8", (dim,), chunksizes=(_CHUNK,))
        st.long_name = "time step index"
        st.units = "1"

    def _abandon(self):
        ds = getattr(self, "ds", None)
        if ds is not None:
            try:
                ds.close()
            except (OSError, RuntimeError):
                pass
        self.ds = None

    @classmethod
    def resume(cls, path, sensors, job, n_records, extras=(), sparse=None):
        """Continue ``path`` after a restart: keep exactly its first ``n_records`` samples.

        Samples written after the checkpoint by the interrupted run (or half-written by a
        failed write) are dropped: the file is rewritten through a temporary name and
        renamed, so the continued record has no gap and no duplicate. Sensors are matched
        by name: a sensor new in this job starts with missing values (NaN) up to the
        restart sample; one the job no longer has keeps its record and is NaN from then on.
        A format-1 file is continued as format 2. A missing file is started afresh
        (``n_records`` must be 0).
        """
        import netCDF4

        path = os.fspath(path)
        sparse = SPARSE_EXTRAS if sparse is None else dict(sparse)
        new = [(s.name, float(s.x), float(s.y)) for s in sensors]
        old = None
        if os.path.exists(path):
            try:
                with netCDF4.Dataset(path, "r") as ds:
                    old = _read_head(ds, n_records, extras, sparse, path)
            except (OSError, RuntimeError) as exc:
                raise OutputError(getattr(exc, "errno", None) or 5, "unreadable file", path,
                                  "resume the sensor records", str(exc).splitlines()[0]
                                  ) from None
        elif n_records:
            raise OutputError(2, "no such file", path, "resume the sensor records",
                              f"the checkpoint expects {n_records} samples")
        positions = new
        if old is not None:
            have = {n for n, _, _ in old["sensors"]}
            positions = old["sensors"] + [s for s in new if s[0] not in have]
        tmp = path + ".resume-tmp"
        w = cls(tmp, sensors, job, extras, sparse, _positions=positions)
        try:
            if old is not None and n_records:
                vals = np.full((n_records, len(positions), len(VARIABLES)), np.nan)
                vals[:, :old["values"].shape[1]] = old["values"]
                w._append_file_columns(old["time"], old["step"], vals, old["extras"])
            w.ds.history += (f"; resumed at sample {n_records} "
                             f"{datetime.datetime.now(datetime.timezone.utc).isoformat()}")
            w.ds.close()
            os.replace(tmp, path)
            w.path = path
            w.ds = netCDF4.Dataset(path, "a")
        except (OSError, RuntimeError) as exc:
            w._abandon()
            if os.path.exists(tmp):
                os.remove(tmp)
            raise output_error(exc, path, "resume the sensor records",
                               "the file is unchanged") from None
        w.n = n_records
        w.n_sparse = {dim: w.ds.dimensions[dim].size for dim in w.n_sparse}
        return w

    def append(self, times, steps, values, extra_values=None):
        """Write a batch of m samples.

        times (m,) s, steps (m,), values (m, n_sensors, 4) in the order of the sensors
        given and of :data:`VARIABLES`, extra_values (m, n_extras) in the order of
        ``extras`` (NaN where a sparse quantity was not evaluated).
        """
        m = len(times)
        if m == 0:
            return
        values = np.asarray(values, dtype=float)
        if values.shape != (m, len(self.columns), len(VARIABLES)):
            raise ValueError(f"values must have shape ({m}, {len(self.columns)}, "
                             f"{len(VARIABLES)}), got {values.shape}")
        full = values
        if len(self.columns) != self.n_file_sensors or np.any(
                self.columns != np.arange(self.n_file_sensors)):
            full = np.full((m, self.n_file_sensors, len(VARIABLES)), np.nan)
            full[:, self.columns, :] = values
        self._append_file_columns(times, steps, full, extra_values)

    def _append_file_columns(self, times, steps, values, extra_values):
        m = len(times)
        ds = self.ds
        sl = slice(self.n, self.n + m)
        times = np.asarray(times, dtype=float)
        try:
            ds["time"][sl] = times
            ds["step"][sl] = np.asarray(steps)
            for q, key in enumerate(VARIABLES):
                ds[key][sl, :] = values[:, :, q]
            written = {}
            if self.extras and extra_values is not None:
                extra_values = np.asarray(extra_values, dtype=float).reshape(m, -1)
                for q, (name, _, _) in enumerate(self.extras):
                    if name not in self.sparse:
                        ds[name][sl] = extra_values[:, q]
                for dim in dict.fromkeys(self.sparse.values()):
                    cols = [q for q, e in enumerate(self.extras) if self.sparse.get(e[0]) == dim]
                    at = np.flatnonzero(np.isfinite(extra_values[:, cols]).any(axis=1))
                    k = self.n_sparse[dim]
                    ssl = slice(k, k + at.size)
                    if at.size:
                        ds[dim][ssl] = times[at]
                        ds[dim.replace("_time", "") + "_step"][ssl] = np.asarray(steps)[at]
                        for q in cols:
                            ds[self.extras[q][0]][ssl] = extra_values[at, q]
                    written[dim] = at.size
            ds.sync()
        except (OSError, RuntimeError) as exc:
            raise output_error(exc, self.path, "write sensor records",
                               f"the file keeps its first {self.n} samples; free space and "
                               "restart from the last checkpoint") from None
        self.n += m
        for dim, k in written.items():
            self.n_sparse[dim] += k

    def close(self):
        if self.ds is None:
            return
        try:
            self.ds.close()
        except (OSError, RuntimeError) as exc:
            raise output_error(exc, self.path, "close the sensor file",
                               f"the file keeps its first {self.n} samples") from None
        finally:
            self.ds = None


def _read_head(ds, n_records, extras, sparse, path):
    """The first ``n_records`` samples of an open sensor file (format 1 or 2) as file-column
    arrays: {"sensors": [(name, x, y)], "time", "step", "values" (n, n_sensors, 4),
    "extras" (n, n_extras) NaN-filled on the main time axis, or None}."""
    have = ds.dimensions["time"].size
    if have < n_records:
        raise OutputError(5, "too few samples", path, "resume the sensor records",
                          f"it holds {have}, the checkpoint expects {n_records}")
    names = _sensor_names(ds)
    xs, ys = ds["x"][:].data, ds["y"][:].data
    out = {"sensors": [(n, float(x), float(y)) for n, x, y in zip(names, xs, ys)]}
    t = np.asarray(ds["time"][:n_records], dtype=float)
    out["time"] = t
    out["step"] = np.asarray(ds["step"][:n_records])
    out["values"] = np.stack([np.ma.filled(ds[k][:n_records, :].astype(float), np.nan)
                              for k in VARIABLES], axis=-1)
    cols = []
    for name, _, _ in extras:
        col = np.full(n_records, np.nan)
        if name in ds.variables:
            var = ds[name]
            if var.dimensions == ("time",):
                col = np.ma.filled(var[:n_records].astype(float), np.nan)
            else:                                   # format 2: on its own time coordinate
                ts = np.asarray(ds[var.dimensions[0]][:], dtype=float)
                vs = np.ma.filled(var[:].astype(float), np.nan)
                idx = np.searchsorted(t, ts)
                ok = (idx < n_records) & (idx < t.size)
                ok[ok] = t[idx[ok]] == ts[ok]
                col[idx[ok]] = vs[ok]
        cols.append(col)
    out["extras"] = np.stack(cols, axis=-1) if cols else None
    return out
