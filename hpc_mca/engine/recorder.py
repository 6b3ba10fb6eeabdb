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
        self._clear()
        # object whose flush(m) (collective) returns, on rank 0, the first columns of the
        # m buffered samples' extras, computed only now (engine.friction.FrictionMonitor)
        self.extra_source = None

    def _clear(self):
        self.times, self.steps, self.values, self.extra = [], [], [], []    # chunks
        self.n = 0

    def record_block(self, t, step, values, extra):
        """The samples of one block: t (k,) s, step (k,), values (k, n_sensors, 4) and
        extra (k, n_extras), NaN where this rank has nothing (copied). Flushes once
        ``flush_every`` samples or more are held (the same point on every rank: every
        rank records the same blocks)."""
        k = len(t)
        if k == 0:
            return
        self.times.append(np.array(t, dtype=float))
        self.steps.append(np.array(step).astype(np.int64))
        self.values.append(np.array(values, dtype=float).reshape(k, self.n_sensors, 4))
        self.extra.append(np.array(extra, dtype=float).reshape(k, self.n_extras))
        self.n += k
        if self.n >= self.flush_every:
            self.flush()

    def flush(self):
        """Collective: every rank must call it at the same point."""
        m = self.n
        if m:
            local = (np.concatenate(self.values), np.concatenate(self.extra))
        else:
            local = (np.zeros((0, self.n_sensors, 4)), np.zeros((0, self.n_extras)))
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
            self.writer.append(np.concatenate(self.times), np.concatenate(self.steps),
                               merged, extra)
        self._clear()
