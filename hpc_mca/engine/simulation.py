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
from hpc_mca.mca.fields import NEAR
from hpc_mca.parallel.decomposition import strip_bounds
from hpc_mca.scenes.build import column_costs, grid_parts, material_table, mca_global_system

# per-item cost estimates for the strip decomposition, s per step (measured kernel rates:
# ~1.5e7 zone-steps/s and ~5e6 automaton-steps/s per core, tools/bench_*.py)
ZONE_COST = 1.0 / 1.5e7
AUTOMATON_COST = 1.0 / 5.0e6


def _coupled_owner(table, solver):
    """Callable gid array -> rank that owns each coupled automaton's left interface column
    (-1 for automata not coupled), read from the grid's current column ranges; None when
    the job has no coupling. The right column is that one's neighbour, held as a ghost."""
    if table is None or not len(table["gid"]):
        return None
    t_gid = np.asarray(table["gid"], dtype=np.int64)
    t_part = np.asarray(table["part"], dtype=np.int64)
    t_col = np.array([solver.parts[p].geom.wrap(int(c)) for p, c in zip(t_part, table["lc"])],
                     dtype=np.int64)

    def owner(gid):
        gid = np.asarray(gid, dtype=np.int64)
        out = np.full(gid.shape, -1, dtype=np.int64)
        k = np.minimum(np.searchsorted(t_gid, gid), len(t_gid) - 1)
        hit = t_gid[k] == gid
        for p, ranges in enumerate(solver.ranges):
            sel = np.flatnonzero(hit & (t_part[k] == p))
            if not len(sel):
                continue
            n_cols = solver.parts[p].geom.n_node_cols
            col = t_col[k[sel]]
            for r, (start, stop) in enumerate(ranges):
                mine = np.mod(col - start, n_cols) < stop - start
                out[sel[mine]] = r
        return out

    return owner


def _friction_monitor(sim, job, mca_global):
    """FrictionMonitor of the mca block with a contact surface, or None."""
    from hpc_mca.engine.friction import FrictionMonitor

    side = getattr(mca_global, "contact_side", None)
    if side is None:
        return None
    x_lo, x_hi, _, _ = job.bounds
    return FrictionMonitor(sim, side, x_hi - x_lo, mca_global.contact_anchor)


def _nearest_automata(sensors, geoms, mca_global):
    """Sensor index -> gid of the automaton nearest to it, for sensors not in a grid part."""
    from hpc_mca.grid.probe import locate

    out = {}
    a = mca_global.a
    for s, sen in enumerate(sensors):
        if locate(geoms, sen.x, sen.y) is not None or a["x"].size == 0:
            continue
        k = int(np.argmin((a["x"] - sen.x) ** 2 + (a["y"] - sen.y) ** 2))
        out[s] = int(a["gid"][k])
    return out


class SimulationError(RuntimeError):
    """The run stopped because the numerical solution failed (message says where/why)."""


# a grid whose stable step fell below this fraction of the initial one is too distorted for
# a Lagrangian grid (zones sheared into needles): the run stops instead of crawling on
DT_COLLAPSE_FRACTION = 0.1
DT_COLLAPSE_STEPS = 50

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
    max_steps : stop when the step counter reaches this value (also after a restart).
    restart : path of a checkpoint to continue from, or None.
    allow_change : job keys (prefixes) that may differ from the checkpointed job.
    """

    def __init__(self, job, world, out_dir=None, max_steps=None, log=print, restart=None,
                 allow_change=()):
        self.job = job
        self.world = world
        self.out_dir = out_dir
        self.log = log if world.rank == 0 else (lambda *a, **k: None)
        self.mats = material_table(job)
        self.geoms = grid_parts(job)
        x_lo, x_hi, _, _ = job.bounds
        mca_global, cpl_table = mca_global_system(job, self.geoms)
        cx, cost = column_costs(self.geoms, zone_cost=ZONE_COST)
        if mca_global is not None:
            cx = np.concatenate([cx, mca_global.a["x"]])
            cost = np.concatenate([cost, np.full(mca_global.n, AUTOMATON_COST)])
        self.strip = strip_bounds(x_lo, x_hi, cx, cost, world.size)
        self.grid = GridSolver(self.geoms, self.mats, job.grid, job.boundaries, job.bounds,
                               world, self.strip)
        self.mca = None
        self.coupling = None
        self.friction = None
        self.mca_probe_gids = {}
        self._mca_rebuild = False
        if mca_global is not None:
            from hpc_mca.mca.distributed import DistributedMCA
            self.mca_probe_gids = _nearest_automata(job.sensors, self.geoms, mca_global)
            period = (x_hi - x_lo) if job.periodic_x else None
            from hpc_mca.mca.boundary import boundary_table
            h_max = max([g.h for g in self.geoms] + [0.0])
            self.mca = DistributedMCA(mca_global, world, self.strip, period,
                                      skin=mca_global.skin, contacts=job.mca.contacts,
                                      boundaries=boundary_table(job, mca_global.a),
                                      min_ghost_width=h_max if cpl_table is not None else 0.0,
                                      coupled_owner=_coupled_owner(cpl_table, self.grid))
            if cpl_table is not None and len(cpl_table["gid"]):
                from hpc_mca.coupling.interface import Coupling
                masses = mca_global.a["mass"][cpl_table["gid"]]
                self.coupling = Coupling(cpl_table, self.geoms, masses)
                self.coupling.add_masses(self.grid)
                self.grid.coupled_nodes = lambda p: self.coupling.interface_nodes(
                    self.grid, self.mca, p)
            self.friction = _friction_monitor(self, job, mca_global)
            self._attach_band(job, mca_global)
            del mca_global
        self.absorbers = None
        if job.absorbers:
            from hpc_mca.engine.absorbers import Absorbers
            self.absorbers = Absorbers(job.absorbers, job.bounds)
            if self.mca is not None:
                self.mca.absorbers = self.absorbers
        self.courant = job.time.courant
        self.dt_stable = self.grid.initial_dt()
        self.dt_grid0 = self.dt_stable
        self._collapsed_steps = 0
        self.dt_mca = np.inf
        if self.mca is not None:
            # fixed for the run: C min(d/c_p, dt_rot) over all automata (PHYSICS.md 1.9)
            self.dt_mca = float(world.min_array([self.mca.sys.stable_dt(1.0)
                                                 if self.mca.sys.n else np.inf])[0])
            self._check_pair_damping(job)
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
        # fault injection for the test-suite: "RANK:STEP" raises an exception on that rank
        # at that step, "kill:RANK:STEP" kills the rank with SIGKILL (no clean-up at all),
        # "killckpt:RANK:STEP" kills it in the middle of that step's checkpoint write
        fault = os.environ.get("HPC_MCA_FAULT", "")
        self._fault = None
        if fault:
            parts = fault.split(":")
            kind = parts[0] if parts[0] in ("kill", "killckpt") else "raise"
            nums = [int(v) for v in parts[-2:]]
            self._fault = (kind, nums[0], nums[1])
        self.snapshot_times = list(job.output.snapshot_times)
        self.next_snapshot_interval = job.output.snapshot_interval or np.inf
        self.ckpt = job.checkpoint
        self.ckpt_dir = self.ckpt.dir or (os.path.join(out_dir, "checkpoints") if out_dir
                                          else None)
        self.next_time_checkpoint = self.ckpt.every_time if self.ckpt.every_time > 0 else np.inf
        self.stop_requested = None       # set by signal handlers / wall-time guard (rank-local)
        self.stop_agreed = False
        self.wall_checkpoint_agreed = False
        self.wall_checkpoint_due = False  # set by the wall-clock cadence (rank 0)
        self.last_checkpoint = None
        self.probes = GridProbes(job.sensors, self.geoms)
        n_records = 0
        if restart is not None:
            n_records = self._restore(restart, allow_change)
        self.recorder = None
        if job.sensors or self.friction is not None:
            from hpc_mca.engine.recorder import SensorRecorder
            from hpc_mca.io.sensors import FRICTION_EXTRAS, SensorWriter
            extras = FRICTION_EXTRAS if self.friction is not None else ()
            writer = None
            if world.rank == 0 and out_dir is not None:
                path = os.path.join(out_dir, "sensors.nc")
                if restart is not None:
                    writer = SensorWriter.resume(path, job.sensors, job, n_records, extras)
                else:
                    writer = SensorWriter(path, job.sensors, job, extras)
            self.recorder = SensorRecorder(world, writer, len(job.sensors),
                                           n_extras=len(extras))
            self.recorder.extra_source = self.friction

    # -- sizes -----------------------------------------------------------------------------
    def estimated_steps(self):
        steps = np.inf if self.n_steps is None else self.n_steps
        if self.end_time is not None:
            dt = self.step_size()
            steps = min(steps, self.step + int(np.ceil((self.end_time - self.t) / dt)))
        return int(steps)

    def automaton_count(self):
        if self.mca is None:
            return 0
        return int(self.world.sum_array([self.mca.n_owned])[0])

    def zone_count(self):
        return int(sum((g.zone_material >= 0).sum() for g in self.geoms))

    # -- the loop --------------------------------------------------------------------------
    def _next_dt(self):
        dt = self.step_size()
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
        if self._fault and self._fault[0] != "killckpt" and \
                self._fault[1:] == (self.world.rank, self.step):
            if self._fault[0] == "kill":
                import signal
                os.kill(os.getpid(), signal.SIGKILL)
            raise RuntimeError(f"injected fault on rank {self.world.rank} at step {self.step}")
        dt = self._next_dt()
        dt_v = dt if self.dt_prev is None else 0.5 * (self.dt_prev + dt)
        check = self.step % self.energy_interval == 0
        ke_m = 0.0
        ie_m = 0.0
        mca_disp2 = 0.0
        mca_err = 0.0
        if self.mca is not None:
            # MCA first: the coupled automata take the old grid state (R^n, V^{n-1/2}) and
            # their forces at t^n go into the interface nodes' update (PHYSICS.md 3.2)
            ke_c = self.coupling.drive(self.grid, self.mca) if self.coupling else 0.0
            n_sub = self.job.mca.substeps
            if n_sub == 1:
                ke_m = self.mca.step(dt, self._mca_rebuild, self.t) - ke_c
                self.work += self.mca.work
            else:
                ke_m = self._mca_substeps(dt, n_sub) - ke_c
            if self.coupling is not None:
                self.mca.exchange_forces()
                self.coupling.forces_to_nodes(self.grid, self.mca)
            mca_disp2 = self.mca.max_displacement2() / self.mca.rebuild_threshold2()
            mca_err = float(self.mca.error is not None)
            if check:
                ie_m = self.mca.elastic_energy()
        if self.absorbers is not None:
            self.absorbers.remember_grid(self.grid)
        ke, work = self.grid.advance_nodes(self.t, dt_v, dt)
        if self.absorbers is not None:
            self.work += self.absorbers.damp_grid(self.grid, self.t + 0.5 * dt, dt_v, dt)
        self.ke_last = ke + ke_m
        self.work += work
        ie_grid = self.grid.internal_energy() if check else 0.0
        self.grid.exchange_halos()
        dt_local, bad = self.grid.advance_zones(dt)
        code = 0.0 if bad is None else float(bad[1])
        if check:
            ke += ke_m
            ie_grid += ie_m
        if check:
            self._check_energy(ke, ie_grid)
        # one reduction per step: next stable step, failure codes, neighbour-list age,
        # stop and checkpoint flags
        red = self.world.min_array([dt_local, -code, -float(self.stop_requested is not None),
                                    -float(self.wall_checkpoint_due), -mca_disp2, -mca_err])
        self.stop_agreed = red[2] < 0
        self.wall_checkpoint_agreed = red[3] < 0
        self.wall_checkpoint_due = False
        self._mca_rebuild = -red[4] > 1.0
        self.t += dt
        self.step += 1
        self.dt_prev = dt
        if red[1] < 0:
            self._fail_zone(bad)
        if red[5] < 0:
            self._fail_mca()
        self.dt_stable = float(red[0])
        if self.dt_stable < DT_COLLAPSE_FRACTION * self.dt_grid0:
            # a collapse that lasts: zones sheared into needles (a zone about to turn
            # inside out is reported as inverted within these steps instead)
            self._collapsed_steps += 1
            if self._collapsed_steps >= DT_COLLAPSE_STEPS:
                self._fail_distortion(dt_local)
        else:
            self._collapsed_steps = 0
        if self.recorder is not None and self.step % self.job.output.sensor_interval == 0:
            extra = self.friction.sample() if self.friction is not None else None
            self.recorder.record(self.t, self.step, self._sample(), extra)
        if self.world.size > 1 and self.step % self.follow_interval == 0:
            if self.grid.follow_positions() and self.coupling is not None:
                # coupled automata follow their columns to the new owners now, before the
                # next step drives them (every rank sees the same moved flag)
                self.mca.redistribute()
                self._mca_rebuild = False

    def _attach_band(self, job, mca_global):
        """The damping band next to the grid interfaces (``[mca] interface_damping``)."""
        rate = job.mca.interface_damping
        if rate <= 0.0:
            return
        a = mca_global.a
        if self.coupling is None:
            raise SimulationError(f"mca.interface_damping = {rate:g}: the job has no "
                                  "automata coupled to a grid part; allowed only with a "
                                  "grid-automata interface (or 0)")
        from hpc_mca.coupling.band import InterfaceBand, band_table

        thickness = job.mca.interface_band or 3.0 * float(a["d"][a["coupled"] != 0].max())
        self.mca.band = InterfaceBand(band_table(a, thickness, rate))

    def _check_pair_damping(self, job):
        """beta dt of every damped material within the stable bound of mca.damping."""
        from hpc_mca.mca.damping import STABLE_BETA_DT

        dt = self.courant * self.dt_mca          # the automata's (sub-)step
        for k, m in enumerate(job.materials):
            if m.pair_damping * dt > STABLE_BETA_DT:
                raise SimulationError(
                    f"materials[{k}].pair_damping = {m.pair_damping:g}: beta dt = "
                    f"{m.pair_damping * dt:.3g} at the automata's step dt = {dt:.4g} s; "
                    f"allowed beta dt <= {STABLE_BETA_DT} (pair_damping <= "
                    f"{STABLE_BETA_DT / dt:.4g} 1/s)")

    def step_size(self):
        """The time step of the next step, s (before the end-of-run clipping)."""
        return self.courant * min(self.dt_stable, self.job.mca.substeps * self.dt_mca)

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

    def _mca_substeps(self, dt, n_sub):
        """``n_sub`` MCA steps of dt/n_sub (collective). Coupled automata start at the
        interface nodes' R^n, V^{n-1/2} and move kinematically, R += dt_sub V; their force
        returned to the grid is the time average over the sub-steps (PHYSICS.md 3.2).
        Returns the kinetic energy at t^n of the first sub-step."""
        mca = self.mca
        a = mca.sys.a
        dts = dt / n_sub
        fx = fy = None
        ke0 = 0.0
        rebuild = self._mca_rebuild
        for s in range(n_sub):
            ke = mca.step(dts, rebuild, self.t + s * dts, advance_coupled=True)
            self.work += mca.work
            if s == 0:
                ke0 = ke
            if fx is None:
                fx, fy = a["fx"].copy(), a["fy"].copy()
            else:
                a_now = mca.sys.a
                if a_now is not a:             # redistributed: restart the average there
                    a = a_now
                    fx, fy = a["fx"] * (s + 1), a["fy"] * (s + 1)
                else:
                    fx += a["fx"]
                    fy += a["fy"]
            if s < n_sub - 1:
                d2 = mca.max_displacement2() / mca.rebuild_threshold2()
                rebuild = -self.world.min_array([-d2])[0] > 1.0
        a["fx"][:] = fx / n_sub
        a["fy"][:] = fy / n_sub
        self._mca_rebuild = False
        return ke0

    def _sample(self):
        """(n_sensors, 4) sensor values owned here (grid probes, then automata), NaN else."""
        out = self.probes.sample(self.grid)
        if self.mca is not None:
            a = self.mca.sys.a
            for s, gid in self.mca_probe_gids.items():
                k = self.mca.local_index(gid)
                if k is not None:
                    out[s] = (a["vx"][k], a["vy"][k], a["sint"][k], -a["smean"][k])
        return out

    def _fail_distortion(self, dt_local):
        """The grid's stable step collapsed: name the worst zone (collective)."""
        mine = None
        if dt_local <= self.dt_stable * (1 + 1e-12) and self.grid.dt_min_zone is not None:
            p, k, j = self.grid.dt_min_zone
            z = self.grid.parts[p].zones[k, j]
            mine = (f"{self.grid.describe_zone(p, k, j)}, equivalent plastic strain "
                    f"{z[L.Z_EPSP]:.3g}")
        msgs = [m for m in self.world.allgather(mine) if m]
        raise SimulationError(
            f"grid too distorted at step {self.step} (t = {self.t:.6g} s): the stable time "
            f"step fell to {self.dt_stable / self.dt_grid0:.1%} of the initial one at "
            f"{msgs[0] if msgs else 'an unknown zone'}; the zones are sheared into needles "
            "(a Lagrangian grid cannot follow this deformation: model the region with "
            "automata)")

    def _fail_mca(self):
        msgs = [m for m in self.world.allgather(self.mca.error) if m]
        raise SimulationError(f"{msgs[0]} (t = {self.t:.6g} s): automata overlap beyond the "
                              "physical limit; the loading or the time step is too large")

    def _check_energy(self, ke_local, ie_local=None, test=True):
        """Global energies at t^n and the energy-growth blow-up test (collective).

        ``test=False`` only records them (at the end of a run the kinetic and internal
        energies are half a step apart, so they are no test of the scheme there)."""
        ie = self.grid.internal_energy() if ie_local is None else ie_local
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
        if test and self.step > 0 and scale > 0 and created > ENERGY_GROWTH_LIMIT * scale:
            raise SimulationError(
                f"energy growth at step {self.step} (t = {self.t:.6g} s): total energy "
                f"{total:.4g} J/m exceeds the work done on the body {w:.4g} J/m by "
                f"{created / scale:.0%}; the explicit scheme is unstable (reduce "
                "time.courant)")

    def _snapshot_due(self):
        """Whether t passed the next snapshot time (explicit list or interval)."""
        due = False
        while self.snapshot_times and self.t >= self.snapshot_times[0] * (1 - 1e-12):
            self.snapshot_times.pop(0)
            due = True
        if self.t >= self.next_snapshot_interval * (1 - 1e-12):
            due = True
            while self.next_snapshot_interval <= self.t * (1 + 1e-12):
                self.next_snapshot_interval += self.job.output.snapshot_interval
        return due

    def save_snapshot(self):
        """Write a field snapshot of the whole domain (collective; rank 0 writes)."""
        from hpc_mca.io.snapshots import snapshot_path, write_snapshot

        state = self.gather_state()
        if self.world.rank == 0:
            write_snapshot(snapshot_path(self.out_dir, self.step), state,
                           {"time": self.t, "step": self.step, "job_name": self.job.name,
                            "geoms": self.geoms})

    def checkpoint_due(self):
        """Whether the cadence asks for a checkpoint after the step just taken."""
        c = self.ckpt
        due = self.wall_checkpoint_agreed
        if c.every_steps > 0 and self.step % c.every_steps == 0:
            due = True
        if self.t >= self.next_time_checkpoint * (1 - 1e-12):
            due = True
            while self.next_time_checkpoint <= self.t * (1 + 1e-12):
                self.next_time_checkpoint += c.every_time
        return due

    def run(self, progress=None, wall_guard=None):
        """Run to the end or to an agreed stop; returns run statistics (same on all ranks).

        wall_guard : optional callable(sim) -> reason or None, polled on rank 0 each step
        (wall-time limit and wall-clock checkpoint cadence live in the CLI).
        """
        total = self.estimated_steps()
        if progress is None:
            progress = Progress(total, self.job.output.progress_interval, self.world.rank == 0)
        t0 = _time.perf_counter()
        step0 = self.step                       # > 0 after a restart
        progress.start(self)
        self.stop_agreed = False
        self.wall_checkpoint_agreed = False
        stopped = None
        while not self.finished():
            if wall_guard is not None and self.world.rank == 0:
                wall_guard(self)
            self.advance()
            progress.update(self)
            if self.stop_agreed:
                stopped = self.stop_requested or "a stop request on another rank"
                break
            if self.out_dir is not None and self._snapshot_due():
                self.save_snapshot()
            if self.ckpt_dir is not None and self.ckpt.enabled and self.checkpoint_due():
                self.save_checkpoint()
        self._check_energy(self.ke_last, self.grid.internal_energy() +
                           (self.mca.elastic_energy() if self.mca is not None else 0.0),
                           test=False)
        if self.ckpt_dir is not None and (self.ckpt.enabled or stopped):
            if self.last_checkpoint is None or self.last_checkpoint[0] != self.step:
                self.save_checkpoint()
        elif self.recorder is not None:
            self.recorder.flush()
        wall = _time.perf_counter() - t0
        progress.finish(self, wall)
        zones = self.zone_count()
        automata = self.automaton_count()
        done = self.step - step0                # steps of this segment
        return {"steps": self.step, "segment_steps": done, "time": self.t, "wall_s": wall,
                "zones": zones, "automata": automata, "ranks": self.world.size,
                "steps_per_s": done / wall if wall > 0 else float("nan"),
                "automaton_steps_per_s": automata * done / wall if wall > 0 else 0.0,
                "columns_handed_over": int(self.world.sum_array([self.grid.columns_moved])[0]),
                **self.link_counts(),
                "zone_steps_per_s": zones * done / wall if wall > 0 else float("nan"),
                "kinetic_energy": self.energy[0], "internal_energy": self.energy[1],
                "external_work": self.energy[2], "stopped": stopped,
                "last_checkpoint": self.last_checkpoint[1] if self.last_checkpoint else None}

    def link_counts(self):
        """{"links_broken", "links_welded"}: events since the start of the run, all ranks
        (collective); zeros without automata."""
        if self.mca is None:
            return {"links_broken": 0, "links_welded": 0}
        b, w = self.world.sum_array([float(self.mca.links_broken),
                                     float(self.mca.links_welded)])
        return {"links_broken": int(b), "links_welded": int(w)}

    # -- checkpoints ------------------------------------------------------------------------
    def save_checkpoint(self):
        """Write a checkpoint of the present state (collective); keep the newest K."""
        from hpc_mca.engine.checkpointing import grid_datasets, mca_datasets, state_attrs
        from hpc_mca.io.checkpoint import checkpoint_name, prune_checkpoints, write_checkpoint

        n_records = 0
        if self.recorder is not None:
            self.recorder.flush()
            n_records = self.recorder.writer.n if self.recorder.writer is not None else 0
        n_records = self.world.bcast(n_records)
        if self.world.rank == 0:
            os.makedirs(self.ckpt_dir, exist_ok=True)
        self.world.barrier()
        path = os.path.join(self.ckpt_dir, checkpoint_name(self.step))
        t0 = _time.perf_counter()
        datasets = grid_datasets(self.grid)
        if self.mca is not None:
            datasets.update(mca_datasets(self.mca, self.world))
        hook = None
        if self._fault and self._fault[0] == "killckpt" and \
                self._fault[1:] == (self.world.rank, self.step):
            import signal
            hook = lambda: os.kill(os.getpid(), signal.SIGKILL)      # noqa: E731
        info = write_checkpoint(path, getattr(self.world, "comm", None),
                                state_attrs(self, n_records), datasets, method=self.ckpt.method,
                                fault_hook=hook)
        self.checkpoint_seconds = _time.perf_counter() - t0
        if self.world.rank == 0:
            prune_checkpoints(self.ckpt_dir, self.ckpt.keep)
            method = info.get("method", "?") if isinstance(info, dict) else "?"
            self.log(f"checkpoint {path} (step {self.step}, t = {self.t:.6e} s, {method}, "
                     f"{self.checkpoint_seconds:.2f} s)", flush=True)
        self.last_checkpoint = (self.step, path)
        return path

    def _restore(self, path, allow_change):
        """Continue from a checkpoint (collective); returns the sensor records to keep."""
        from hpc_mca.engine.checkpointing import (FORMAT_VERSION, RestartError,
                                                  check_compatible, restore_grid, restore_mca)
        from hpc_mca.io.checkpoint import read_checkpoint

        comm = getattr(self.world, "comm", None)
        attrs, _ = read_checkpoint(path, comm, select={}, verify=True)
        if int(attrs.get("state_format_version", -1)) != FORMAT_VERSION:
            raise RestartError(f"{path}: checkpoint format version "
                               f"{attrs.get('state_format_version')} is not {FORMAT_VERSION}")
        changed = check_compatible(path, str(attrs["job_text"]), self.job.text, allow_change)
        if changed:
            self.log(f"restart: job keys changed since the checkpoint: {', '.join(changed)}")

        def read(select):
            return read_checkpoint(path, comm, select=select, verify=False)

        restore_grid(self.grid, path, self.world, read)
        if self.mca is not None:
            self.mca.nstep = int(attrs["step"])
            restore_mca(self.mca, self.world, read)
            self._mca_rebuild = False
        self.step = int(attrs["step"])
        self.t = float(attrs["time"])
        self.dt_prev = None if float(attrs["dt_prev"]) < 0 else float(attrs["dt_prev"])
        self.dt_stable = float(attrs["dt_stable"])
        e0 = float(attrs["e0"])
        self.e0 = None if np.isnan(e0) else e0
        self.e_max = float(attrs["e_max"])
        self.w_max = float(attrs["w_max"])
        self.work = float(attrs["work_total"]) if self.world.rank == 0 else 0.0
        if self.mca is not None:
            # totals on rank 0 (an older checkpoint carries none: counted from here)
            first = self.world.rank == 0
            self.mca.links_broken = int(attrs.get("links_broken", 0)) if first else 0
            self.mca.links_welded = int(attrs.get("links_welded", 0)) if first else 0
        self.next_time_checkpoint = float(attrs["next_time_checkpoint"])
        if self.ckpt.every_time > 0 and not np.isfinite(self.next_time_checkpoint):
            self.next_time_checkpoint = self.t + self.ckpt.every_time
        self.last_checkpoint = (self.step, path)
        self.snapshot_times = [x for x in self.snapshot_times if x > self.t * (1 + 1e-12)]
        si = self.job.output.snapshot_interval
        if si > 0:
            self.next_snapshot_interval = (np.floor(self.t / si * (1 + 1e-12)) + 1) * si
        self.log(f"restart from {path}: step {self.step}, t = {self.t:.6e} s "
                 f"(written on {int(attrs['nprocs'])} rank(s), now {self.world.size})")
        return int(attrs["sensor_records"])

    def close(self):
        if self.recorder is not None and self.recorder.writer is not None:
            self.recorder.writer.close()

    # -- state in global index order --------------------------------------------------------
    def gather_state(self):
        """Global node and zone arrays of every part on rank 0 (None elsewhere).

        Returns a dict ``{"part<p>_nodes": (n_node_cols, ny+1, NODE_NF),
        "part<p>_zones": (nxz, ny, ZONE_NF)}`` in global column order, independent of
        the decomposition (used by dumps and the rank-count determinism tests), and the
        automata and their pairs (``mca_a_*`` by gid, ``mca_p_*`` in (gid_i, gid_j) order,
        linked and contact pairs only).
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
        if self.mca is not None:
            pieces = self.world.gather(self.mca.owned_state(), root=0)
            if self.world.rank == 0:
                a = {k: np.concatenate([pc[0][k] for pc in pieces]) for k in pieces[0][0]}
                pr = {k: np.concatenate([pc[1][k] for pc in pieces]) for k in pieces[0][1]}
                oa = np.argsort(a["gid"], kind="stable")
                op = np.lexsort((pr["gid_j"], pr["gid_i"]))
                # candidates of the neighbour lists (NEAR: no history) depend on when the
                # lists were last rebuilt, which depends on the decomposition: bookkeeping,
                # like xb/yb, not state
                op = op[pr["state"][op] != NEAR]
                for k, v in a.items():
                    if k not in ("xb", "yb"):          # neighbour-list bookkeeping only
                        out[f"mca_a_{k}"] = v[oa]
                for k, v in pr.items():
                    out[f"mca_p_{k}"] = v[op]
        return out if self.world.rank == 0 else None
