"""The time loop: stable step, solver stages, sensors, diagnostics and blow-up detection.

One step (PHYSICS.md §2.1): node velocities and displacements (forces at t^n), halo
exchange of node columns, zone stresses at t^{n+1}; then one global reduction that gives
the next stable step and tells every rank whether any rank met a numerical failure.
"""
import os
import time as _time

import numpy as np

from hpc_mca.engine.progress import Progress
from hpc_mca.grid import layout as L
from hpc_mca.grid.probe import GridProbes
from hpc_mca.grid.solver import GridSolver
from hpc_mca.parallel.decomposition import strip_bounds
from hpc_mca.scenes.build import column_costs, grid_parts, material_table


class SimulationError(RuntimeError):
    """The run stopped because the numerical solution failed (message says where/why)."""


# relative energy created out of nothing above which a run is declared unstable: leapfrog
# energy oscillates by O((omega dt)^2) << 1 % for resolved waves, a blow-up grows without bound
ENERGY_GROWTH_LIMIT = 0.1


class Simulation:
    """A job set up on this rank.

    Parameters
    ----------
    job : validated :class:`hpc_mca.config.Job`.
    world : communicator wrapper.
    out_dir : output directory (created by the caller) or None for no files.
    max_steps : optional cap on the number of steps (overrides the job's end).
    """

    def __init__(self, job, world, out_dir=None, max_steps=None, log=print):
        self.job = job
        self.world = world
        self.out_dir = out_dir
        self.log = log if world.rank == 0 else (lambda *a, **k: None)
        self.mats = material_table(job)
        self.geoms = grid_parts(job)
        x_lo, x_hi, _, _ = job.bounds
        cx, cost = column_costs(self.geoms)
        self.strip = strip_bounds(x_lo, x_hi, cx, cost, world.size)
        self.grid = GridSolver(self.geoms, self.mats, job.grid, job.boundaries, job.bounds,
                               world, self.strip)
        self.courant = job.time.courant
        self.dt_stable = self.grid.initial_dt()
        self.t = 0.0
        self.step = 0
        self.dt_prev = None
        self.end_time = job.time.end
        self.n_steps = job.time.steps
        if max_steps is not None:
            self.n_steps = max_steps if self.n_steps is None else min(self.n_steps, max_steps)
        self.energy_interval = 50
        self.follow_interval = 20
        self.work = 0.0            # local accumulated external work, J/m
        self.ke_last = 0.0
        self.e_max = 0.0
        self.e0 = None
        self.w_max = 0.0
        self.energy = (0.0, 0.0, 0.0)     # (kinetic, internal, external work) global
        self.energy_history = []          # (step, t, kinetic, internal, work) at checks
        # fault injection for the test-suite: raise on one rank at one step
        fault = os.environ.get("HPC_MCA_FAULT", "")          # "RANK:STEP"
        self._fault = tuple(int(v) for v in fault.split(":")) if fault else None
        self.probes = GridProbes(job.sensors, self.geoms)
        self.recorder = None
        if job.sensors:
            from hpc_mca.io.sensors import SensorRecorder, SensorWriter
            writer = None
            if world.rank == 0 and out_dir is not None:
                writer = SensorWriter(os.path.join(out_dir, "sensors.nc"), job.sensors, job)
            self.recorder = SensorRecorder(world, writer, len(job.sensors))

    # -- sizes -----------------------------------------------------------------------------
    def estimated_steps(self):
        steps = np.inf if self.n_steps is None else self.n_steps
        if self.end_time is not None:
            steps = min(steps, int(np.ceil(self.end_time / (self.courant * self.dt_stable))))
        return int(steps)

    def zone_count(self):
        return int(sum((g.zone_material >= 0).sum() for g in self.geoms))

    # -- the loop --------------------------------------------------------------------------
    def _next_dt(self):
        dt = self.courant * self.dt_stable
        if self.end_time is not None:
            remaining = self.end_time - self.t
            if remaining < dt * (1.0 + 1e-9):
                dt = remaining
        return dt

    def finished(self):
        if self.n_steps is not None and self.step >= self.n_steps:
            return True
        return self.end_time is not None and self.t >= self.end_time * (1.0 - 1e-12)

    def advance(self):
        """One time step of every solver on this rank (collective)."""
        if self._fault and self._fault == (self.world.rank, self.step):
            raise RuntimeError(f"injected fault on rank {self.world.rank} at step {self.step}")
        dt = self._next_dt()
        dt_v = dt if self.dt_prev is None else 0.5 * (self.dt_prev + dt)
        ke, work = self.grid.advance_nodes(self.t, dt_v, dt)
        self.ke_last = ke
        self.work += work
        if self.step % self.energy_interval == 0:
            self._check_energy(ke)
        self.grid.exchange_halos()
        dt_local, bad = self.grid.advance_zones(dt)
        code = 0.0 if bad is None else float(bad[1])
        red = self.world.min_array([dt_local, -code])
        self.t += dt
        self.step += 1
        self.dt_prev = dt
        if red[1] < 0:
            self._fail_zone(bad)
        self.dt_stable = float(red[0])
        if self.recorder is not None and self.step % self.job.output.sensor_interval == 0:
            self.recorder.record(self.t, self.step, self.probes.sample(self.grid))
        if self.world.size > 1 and self.step % self.follow_interval == 0:
            self.grid.follow_positions()

    def _fail_zone(self, bad):
        mine = None
        if bad is not None:
            p, code, k, j = bad
            what = "inverted (non-positive area)" if code == L.ERR_INVERTED else "non-finite"
            mine = (f"{what} zone: {self.grid.describe_zone(p, k, j)} at step {self.step} "
                    f"(t = {self.t:.6g} s)")
        msgs = [m for m in self.world.allgather(mine) if m]
        raise SimulationError(msgs[0] + "; the time step or the deformation is beyond what "
                              "the grid can follow")

    def _check_energy(self, ke_local):
        """Global energies at t^n and the energy-growth blow-up test (collective)."""
        ie = self.grid.internal_energy()
        ke, ie, w = self.world.sum_array([ke_local, ie, self.work])
        self.energy = (ke, ie, w)
        self.energy_history.append((self.step, self.t, ke, ie, w))
        total = ke + ie
        if not np.isfinite(total):
            raise SimulationError(f"non-finite energy at step {self.step} (t = {self.t:.6g} s): "
                                  "numerical blow-up")
        self.e_max = max(self.e_max, abs(total))
        self.w_max = max(self.w_max, abs(w))
        if self.e0 is None:
            self.e0 = total - w            # energy present at the start (initial fields)
        created = total - w - self.e0
        scale = max(self.e_max, self.w_max)
        if self.step > 0 and scale > 0 and created > ENERGY_GROWTH_LIMIT * scale:
            raise SimulationError(
                f"energy growth at step {self.step} (t = {self.t:.6g} s): total energy "
                f"{total:.4g} J/m exceeds the work done on the body {w:.4g} J/m by "
                f"{created / scale:.0%}; the explicit scheme is unstable (reduce "
                "time.courant)")

    def run(self, progress=None):
        """Run to the end; returns a dict of run statistics (same on all ranks)."""
        total = self.estimated_steps()
        if progress is None:
            progress = Progress(total, self.job.output.progress_interval, self.world.rank == 0)
        t0 = _time.perf_counter()
        progress.start(self)
        while not self.finished():
            self.advance()
            progress.update(self)
        self._check_energy(self.ke_last)
        if self.recorder is not None:
            self.recorder.flush()
        wall = _time.perf_counter() - t0
        progress.finish(self, wall)
        zones = self.zone_count()
        return {"steps": self.step, "time": self.t, "wall_s": wall,
                "zones": zones, "ranks": self.world.size,
                "columns_handed_over": int(self.world.sum_array([self.grid.columns_moved])[0]),
                "zone_steps_per_s": zones * self.step / wall if wall > 0 else float("nan"),
                "kinetic_energy": self.energy[0], "internal_energy": self.energy[1],
                "external_work": self.energy[2]}

    def close(self):
        if self.recorder is not None and self.recorder.writer is not None:
            self.recorder.writer.close()

    # -- state in global index order --------------------------------------------------------
    def gather_state(self):
        """Global node and zone arrays of every part on rank 0 (None elsewhere).

        Returns a dict ``{"part<p>_nodes": (n_node_cols, ny+1, NODE_NF),
        "part<p>_zones": (nxz, ny, ZONE_NF)}`` in global column order, independent of
        the decomposition (used by dumps and the rank-count determinism tests).
        """
        out = {}
        for p, part in enumerate(self.grid.parts):
            n = part.n_owned
            mine = (part.start, part.nodes[1:n + 1].copy(), part.zones[1:n + 1].copy())
            pieces = self.world.gather(mine, root=0)
            if self.world.rank != 0:
                continue
            g = part.geom
            nodes = np.zeros((g.n_node_cols,) + part.nodes.shape[1:])
            zones = np.zeros((g.n_node_cols,) + part.zones.shape[1:])
            for start, nd, zn in pieces:
                cols = (start + np.arange(len(nd))) % g.n_node_cols
                nodes[cols] = nd
                zones[cols] = zn
            out[f"part{p}_nodes"] = nodes
            out[f"part{p}_zones"] = zones[:g.nxz]
        return out if self.world.rank == 0 else None
