"""Sensor samples of a running job: buffered on every rank, handed to rank 0's writer.

Each rank records its own sensors' values (NaN for sensors it does not own); every
``flush_every`` samples one gather merges them on rank 0, which appends them to the
netCDF file (:class:`hpc_mca.io.sensors.SensorWriter`).
"""
import numpy as np


class SensorRecorder:
    """Buffers samples on every rank and hands them to rank 0's writer in batches."""

    def __init__(self, world, writer, n_sensors, flush_every=256, n_extras=0):
        self.world = world
        self.writer = writer            # None on ranks other than 0
        self.n_sensors = n_sensors
        self.n_extras = n_extras
        self.flush_every = flush_every
        self.times, self.steps, self.values, self.extra = [], [], [], []
        # object whose flush(m) (collective) returns, on rank 0, the first columns of the
        # m buffered samples' extras, computed only now (engine.friction.FrictionMonitor)
        self.extra_source = None

    def record(self, t, step, values, extra=None):
        """values (n_sensors, 4) and extra (n_extras,): NaN where this rank has nothing."""
        self.times.append(t)
        self.steps.append(step)
        self.values.append(values)
        self.extra.append(np.full(self.n_extras, np.nan) if extra is None else extra)
        if len(self.times) >= self.flush_every:
            self.flush()

    def flush(self):
        """Collective: every rank must call it at the same point."""
        m = len(self.times)
        local = (np.array(self.values).reshape(m, self.n_sensors, 4),
                 np.array(self.extra).reshape(m, self.n_extras))
        parts = self.world.gather(local, root=0)
        late = self.extra_source.flush(m) if self.extra_source is not None else None
        if self.writer is not None and m:
            merged = parts[0][0].copy()
            extra = parts[0][1].copy()
            for pv, pe in parts[1:]:
                merged = np.where(np.isnan(merged), pv, merged)
                extra = np.where(np.isnan(extra), pe, extra)
            if late is not None:
                extra[:, :late.shape[1]] = late
            self.writer.append(self.times, self.steps, merged, extra)
        self.times, self.steps, self.values, self.extra = [], [], [], []
