"""The run loop: blocks of compiled steps, and around them the schedules of sensors, snapshots,
checkpoints and energy checks, the stop requests, the blow-up guards and the run's totals.

:class:`Runner` drives a :class:`~hpc_mca.scenes.assemble.Model` with a
:class:`~hpc_mca.engine.stepper.Stepper`. It owns the run's clock (time, step, step sizes,
energy bookkeeping: the ``C_*`` entries of :mod:`hpc_mca.engine.stages`), the sensor records
and the checkpoints; every call that says "collective" must be made on every rank.
"""
import math
import os
import time as _time

import numpy as np

from hpc_mca import __version__
from hpc_mca.engine import stages as S
from hpc_mca.engine.progress import Progress
from hpc_mca.engine.schedule import Schedule
from hpc_mca.engine.stepper import Stepper, step_size
from hpc_mca.grid import layout as L
from hpc_mca.grid.linear import error_text as linear_error_text
from hpc_mca.mca.fields import NEAR

# relative energy created out of nothing above which a run is declared unstable: leapfrog
# energy oscillates by O((omega dt)^2) << 1 % for resolved waves, a blow-up grows without bound
ENERGY_GROWTH_LIMIT = 0.1
# the energy that coordinate round-off alone puts into a run, relative to this estimate
# (roundoff_energy): below ENERGY_FLOOR_FACTOR x it, created energy is no sign of instability
ENERGY_FLOOR_FACTOR = 1e6
ENERGY_INTERVAL = 50            # steps between two energy checks
FORMAT_VERSION = 2              # of the checkpoint's state (datasets and attributes; 2: the
#                                 automata's contact_side and anchor fields)
RESTART_VERSIONS = (1, 2)       # state formats a restart reads (1: those two fields are
#                                 taken from the job's lattice, as the set-up gives them)
SAMPLE_CAPACITY = 64            # sensor samples one compiled block may take
ENERGY_RECORDS = 32             # energy checks one compiled block may take
# steps of one compiled block at most: BLOCK_ITEM_STEPS / (zones + automata of the job), within
# [ENERGY_INTERVAL, BLOCK_STEPS_MAX] (the same on every rank; the block returns to Python,
# where signals, the wall-time guard and the progress line are seen, at least this often)
BLOCK_ITEM_STEPS = 2e7
BLOCK_STEPS_MAX = 1000
BALANCE_EVERY = 200             # steps between two load-balance measurements (P > 1)
BALANCE_RECORDS = 400           # at most this many in summary.json (older ones thinned)


def _clock_entry(index, doc, kind=float, writable=False):
    """A Runner attribute that is entry ``index`` of its clock (engine.stages.C_*)."""
    def get(self):
        return kind(self.clk[index])

    def put(self, value):
        self.clk[index] = value
    return property(get, put if writable else None, doc=doc)


class SimulationError(RuntimeError):
    """The run stopped because the numerical solution failed (message says where/why)."""


class SampleBuffer:
    """The sensor samples of one block: values (cap, n_sensors, 4), t, step, dt (the step
    that ends at the sample, s: leapfrog velocities belong to t - dt/2), the friction
    measures of the one-rank path (friction force, normal force, links broken, links
    welded), and the QFL thickness (NaN where not evaluated)."""

    def __init__(self, n_sensors, cap=SAMPLE_CAPACITY):
        self.values = np.zeros((cap, max(n_sensors, 0), 4))
        self.energy = np.zeros((ENERGY_RECORDS, S.E_NF))   # the block's energy checks
        self.t = np.zeros(cap)
        self.step = np.zeros(cap)
        self.dt = np.zeros(cap)         # the step that ends at the sample, s
        self.fric = np.full((cap, 4), np.nan)
        self.qfl = np.full(cap, np.nan)
        self.terms = []              # per sample of the stages' path: friction pair terms
        self.n = 0
        self.runner = None

    def full(self):
        return self.n >= self.t.shape[0]

    def take_staged(self, stepper, clk):
        """Sample now (P ranks: the stages' path; collective when a QFL is due)."""
        k = self.n
        S.sample_sensors(stepper.GRID, stepper.SENS, stepper.MCA[0], self.values[k])
        self.t[k] = clk[S.C_T]
        self.step[k] = clk[S.C_STEP]
        self.dt[k] = clk[S.C_DT_PREV]
        fr = stepper.m.friction
        if fr is not None:
            self.terms.append(fr.terms())
            if fr.qfl_due(self.runner.sample_index(int(clk[S.C_STEP]))):
                self.qfl[k] = fr.qfl_thickness()
        self.n = k + 1


class Runner:
    """A run of a model on this rank.

    Parameters
    ----------
    model : the rank's Model (scenes.assemble).
    out_dir : output directory (created by the caller) or None for no files.
    max_steps : stop when the step counter reaches this value (also after a restart).
    restart : path of a checkpoint to continue from, or None.
    allow_change : job keys (prefixes) that may differ from the checkpointed job.
    """

    def __init__(self, model, out_dir=None, max_steps=None, log=print, restart=None,
                 allow_change=()):
        self.m = model
        self.job = job = model.job
        self.world = model.world
        self.out_dir = out_dir
        self.log = log if self.world.rank == 0 else (lambda *a, **k: None)
        self.clk = np.zeros(S.C_N)
        c = self.clk
        c[S.C_COURANT] = job.time.courant
        c[S.C_DT_STABLE] = model.dt_grid0
        c[S.C_DT_GRID0] = model.dt_grid0
        c[S.C_DT_MCA] = job.mca.substeps * model.dt_mca
        c[S.C_DT_PREV] = -1.0
        c[S.C_END] = job.time.end if job.time.end is not None else math.inf
        n_steps = job.time.steps
        self.max_steps = max_steps
        if max_steps is not None:
            n_steps = max_steps if n_steps is None else min(n_steps, max_steps)
        self.n_steps = n_steps
        self.provenance = {}             # version, command, ranks, host, start (the CLI's)
        self.log_write = None            # callable(text): the run log (the CLI's), or None
        c[S.C_NSTEPS] = n_steps if n_steps is not None else math.inf
        c[S.C_E_EVERY] = ENERGY_INTERVAL
        c[S.C_STOP_TIME] = math.inf
        c[S.C_STOP_STEP] = math.inf
        if model.mca is not None:
            c[S.C_MD2_LIMIT] = model.mca.rebuild_threshold2()
        else:
            c[S.C_MD2_LIMIT] = math.inf
        self.energy_interval = ENERGY_INTERVAL
        c[S.C_E0] = math.nan              # the energy test's state (engine.stages.energy_check)
        c[S.C_E_MAX] = 0.0
        c[S.C_W_MAX] = 0.0
        c[S.C_E_FLOOR] = ENERGY_FLOOR_FACTOR * roundoff_energy(job)
        c[S.C_E_LIMIT] = ENERGY_GROWTH_LIMIT
        self._block_steps = None          # steps per compiled block (_steps_per_block)
        self.energy = (0.0, 0.0, 0.0)     # (kinetic, internal, external work) global
        self.energy_history = []          # (step, t, kinetic, internal, work) at checks
        self.snapshots = Schedule(every_time=job.output.snapshot_interval,
                                  at_times=job.output.snapshot_times)
        self.ckpt = job.checkpoint
        self.checkpoints = Schedule(every_steps=self.ckpt.every_steps,
                                    every_time=self.ckpt.every_time,
                                    every_wall=self.ckpt.every_wall)
        self.ckpt_dir = self.ckpt.dir or (os.path.join(out_dir, "checkpoints") if out_dir
                                          else None)
        self.last_checkpoint = None
        self.checkpoint_seconds = 1.0
        self.stop_requested = None       # set by signal handlers / wall-time guard (rank-local)
        self.wall_checkpoint_due = False  # set by the wall-clock cadence (rank 0)
        self._fault = _parse_fault(os.environ.get("HPC_MCA_FAULT", ""))
        self.stepper = Stepper(model)
        self.balance = []               # (step, max/mean compute time, max/mean estimate)
        self._balance_last = 0.0
        self._balance_step = 0
        from hpc_mca.engine.rebalance import Rebalancer
        self.rebalancer = Rebalancer(model, job.mca.rebalance, BALANCE_EVERY)
        self.samples = SampleBuffer(len(job.sensors))
        self.samples.runner = self
        self.recording = bool(job.sensors) or model.friction is not None
        c[S.C_S_EVERY] = job.output.sensor_interval if self.recording else math.inf
        n_records = 0
        if restart is not None:
            n_records = self._restore(restart, allow_change)
        self.recorder = None
        if self.recording:
            self._open_recorder(restart is not None, n_records)

    # -- bookkeeping ------------------------------------------------------------------------------
    # the run's scalars live in the clock, where the compiled blocks update them
    t = _clock_entry(S.C_T, "simulated time, s")
    step = _clock_entry(S.C_STEP, "steps taken", int)
    courant = _clock_entry(S.C_COURANT, "Courant factor of the step", writable=True)
    work = _clock_entry(S.C_WORK, "external work done on this rank's part, J/m")
    e_max = _clock_entry(S.C_E_MAX, "largest |kinetic + internal energy| at a check, J/m")
    w_max = _clock_entry(S.C_W_MAX, "largest |external work| at a check, J/m")
    e_floor = _clock_entry(S.C_E_FLOOR, "round-off floor of the energy test's scale, J/m")

    @property
    def e0(self):
        """Energy present at the first check (J/m), or None before it."""
        e0 = float(self.clk[S.C_E0])
        return None if math.isnan(e0) else e0

    def sample_index(self, step):
        """Index (0, 1, ...) of the sensor sample taken at this step."""
        return step // self.job.output.sensor_interval - 1

    def step_size(self):
        """The time step of the next step, s (before the end-of-run clipping)."""
        c = self.clk
        return step_size(c[S.C_COURANT], c[S.C_DT_STABLE], self.m.dt_mca, self.job.mca.substeps)

    def estimated_steps(self):
        steps = math.inf if self.n_steps is None else self.n_steps
        if self.job.time.end is not None:
            steps = min(steps, self.step + int(np.ceil((self.job.time.end - self.t)
                                                      / self.step_size())))
        return int(steps)

    def finished(self):
        return bool(S.finished(self.clk))

    def job_finished(self):
        """Whether the job itself is done (its end time or step count reached), as opposed
        to a stop at ``--steps``."""
        c = self.clk
        if self.job.time.steps is not None and self.step >= self.job.time.steps:
            return True
        return self.job.time.end is not None and c[S.C_T] >= self.job.time.end * (1.0 - 1e-12)

    def compile(self):
        """Compile (or load from numba's cache) the kernels of this run now, so that the
        progress rate and ETA start after it; returns the seconds it took (collective)."""
        t0 = _time.perf_counter()
        st = self.stepper
        st.bind()
        b = self.samples
        if st.fused:
            # one rank: the whole step is run_block (K = 0 steps: compiles, runs nothing)
            S.run_block(0, self.clk.copy(), st.report.copy(), st.err, st.GRID, st.GNUM,
                        st.GBC, st.H, st.CPL, st.ABS, self.m.mca is not None, st.MCA, st.MX,
                        st.MBC, st.BAND, st.SENS, st.FR, b.values, b.t, b.step, b.dt, b.fric,
                        b.energy)
        else:
            # several ranks never call run_block: its compilation (the largest kernel) would
            # only cost start-up time; the staged calls compile at the first step
            from hpc_mca.mca.distributed import pack_fields, unpack_fields
            f = (np.zeros(1), np.zeros(1))
            pack_fields(f, np.zeros(0, np.int64), np.zeros((0, 2)))
            unpack_fields(np.zeros((0, 2)), f, 0)
            st.warm_up(self.clk, b)      # the compiled several-rank block
        seconds = _time.perf_counter() - t0
        return -float(self.world.min_array([-seconds])[0])

    def automaton_count(self):
        return self.m.mca.count() if self.m.mca is not None else 0

    def zone_count(self):
        return self.m.counts.get("zones", 0)

    def _open_recorder(self, resumed, n_records):
        from hpc_mca.engine.recorder import SensorRecorder
        from hpc_mca.io.sensors import FRICTION_EXTRAS, VELOCITY_TIME, SensorWriter

        job = self.job
        # the friction series come first (the monitor fills the leading columns at a flush)
        extras = (FRICTION_EXTRAS if self.m.friction is not None else ()) + (VELOCITY_TIME,)
        names = [e[0] for e in extras]
        self._qfl_col = names.index("qfl_thickness") if "qfl_thickness" in names else None
        self._vt_col = names.index(VELOCITY_TIME[0])
        writer = None
        if self.world.rank == 0 and self.out_dir is not None:
            path = os.path.join(self.out_dir, "sensors.nc")
            if resumed:
                writer = SensorWriter.resume(path, job.sensors, job, n_records, extras)
            else:
                writer = SensorWriter(path, job.sensors, job, extras)
            self._writer = writer
        self.recorder = SensorRecorder(self.world, writer, len(job.sensors),
                                       n_extras=len(extras))
        self.recorder.extra_source = self.m.friction

    # -- the loop -----------------------------------------------------------------------------------
    def _block_limits(self):
        """Steps the next block may take and where it must stop (step, simulated time)."""
        c = self.clk
        step = self.step
        stop_step = self.checkpoints.next_step_after(step) if self.ckpt_dir else math.inf
        if self.m.friction is not None and self.recording:
            # the next sample that carries a QFL evaluation: a collective Python call
            every = self.job.output.sensor_interval
            qfl_every = self.m.friction.qfl_every
            n_next = self.sample_index(step) + 1
            n_q = n_next + (-n_next) % qfl_every
            stop_step = min(stop_step, (n_q + 1) * every)
        f = self._fault
        if f is not None and f[0] != "killckpt" and f[1] == self.world.rank and f[2] > step:
            stop_step = min(stop_step, f[2])
        c[S.C_STOP_STEP] = stop_step
        stop_time = math.inf
        if self.out_dir is not None:
            stop_time = min(stop_time, self.snapshots.next_event_time())
        if self.ckpt_dir is not None:
            stop_time = min(stop_time, self.checkpoints.next_event_time())
        c[S.C_STOP_TIME] = stop_time
        if self.world.size > 1:
            # the load-balance measurement (and re-cut) every BALANCE_EVERY steps
            c[S.C_STOP_STEP] = min(c[S.C_STOP_STEP], self._balance_step + BALANCE_EVERY)
        if self._block_steps is None:
            self._block_steps = self._steps_per_block()
        return self._block_steps

    def _steps_per_block(self):
        """Steps one compiled block may take (the same on every rank; collective)."""
        items = self.zone_count() + self.automaton_count()
        return int(min(BLOCK_STEPS_MAX, max(ENERGY_INTERVAL, BLOCK_ITEM_STEPS / max(items, 1))))

    def run(self, progress=None, wall_guard=None):
        """Run to the end or to an agreed stop; returns run statistics (same on all ranks).

        wall_guard : optional callable(runner) -> None, polled on rank 0 between blocks (one
        rank) or before every step (P ranks); it may set ``stop_requested`` or
        ``wall_checkpoint_due`` (wall-time limit and wall-clock checkpoint cadence).
        """
        total = self.estimated_steps()
        if progress is None:
            progress = Progress(total, self.job.output.progress_interval, self.world.rank == 0,
                                log=self.log_write)
        self.progress = progress
        t0 = _time.perf_counter()
        self._comm_s0 = self.world.traffic.seconds      # the loop's communication time only
        step0 = self.step
        progress.start(self)
        stopped = None
        st = self.stepper
        poll = None
        if wall_guard is not None and self.world.rank == 0:
            def poll():
                wall_guard(self)
                st.stop_flag = self.stop_requested is not None
                st.wall_checkpoint_flag = st.wall_checkpoint_flag or self.wall_checkpoint_due
                self.wall_checkpoint_due = False
        st.poll = poll
        st.stop_source = lambda: self.stop_requested is not None
        while not self.finished():
            if self.world.size == 1:
                if poll is not None:
                    poll()
                st.stop_flag = self.stop_requested is not None
                if st.stop_flag:
                    stopped = self.stop_requested
                    break
            self._maybe_fault()
            K = self._block_limits()
            self.samples.n = 0
            done = st.block(K, self.clk, self.samples)
            status = int(st.report[S.R_STATUS])
            self._drain_samples()
            self._drain_energy()
            if status in (S.ST_ZONE, S.ST_OVERLAP, S.ST_COLLAPSE):
                self._fail(status)
            if status == S.ST_ENERGY:
                self._check_energy(st.report[S.R_KE], st.report[S.R_IE])
            progress.update(self)
            agreed_stop = self.world.size > 1 and st.last is not None and st.last.stop
            wall_ckpt = self.world.size > 1 and st.last is not None and st.last.wall_checkpoint
            if self.world.size == 1:
                wall_ckpt = st.wall_checkpoint_flag
                st.wall_checkpoint_flag = False
            if agreed_stop:
                stopped = self.stop_requested or "a stop request on another rank"
                break
            if done == 0:
                break
            if self.world.size > 1 and self.step - self._balance_step >= BALANCE_EVERY:
                self._measure_balance()
                if self.rebalancer.maybe_recut(self.step) is not None:
                    st.bind()
            if self.out_dir is not None and self.snapshots.due(self.step, self.t):
                self.save_snapshot()
            if self.ckpt_dir is not None and self.ckpt.enabled and \
                    self.checkpoints.due(self.step, self.t, wall_ckpt):
                self.save_checkpoint()
        loop_s = _time.perf_counter() - t0
        if stopped is None and self.max_steps is not None and not self.job_finished():
            stopped = f"--steps {self.max_steps}"
        ie = S.grid_internal_energy(st.GRID)
        if self.m.mca is not None:
            ie += self.m.mca.elastic_energy()
        self._check_energy(self.clk[S.C_KE_LAST], ie, test=False)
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
        grid = self.m.grid
        moved = int(self.world.sum_array([grid.columns_moved])[0])
        hand_s = float(self.world.min_array([-grid.handover_seconds])[0])
        links = self.m.mca.state_attrs() if self.m.mca is not None else \
            {"links_broken": 0, "links_welded": 0}
        comm = self._traffic_summary(done)
        comm["load_balance"] = {"every_steps": BALANCE_EVERY, "imbalance": self.balance,
                                "recuts": [list(r) for r in self.rebalancer.recuts],
                                "rebalance_threshold": self.rebalancer.threshold,
                                "compute_s_per_rank": self.world.allgather(
                                    self.stepper.compute_s)}
        comm["step_split"] = self._step_split(loop_s)
        return {"steps": self.step, "segment_steps": done, "time": self.t, "wall_s": wall,
                "zones": zones, "automata": automata, "ranks": self.world.size,
                "step_path": self.stepper.path,
                "steps_per_s": done / wall if wall > 0 else float("nan"),
                "automaton_steps_per_s": automata * done / wall if wall > 0 else 0.0,
                "columns_handed_over": moved, "handover_s": -hand_s,
                # the same decisions on every rank (collective): rank 0's counts
                "neighbour_rebuilds": dict(zip(("kept", "migrated"), self.m.mca.rebuilds))
                if self.m.mca is not None else {"kept": 0, "migrated": 0},
                **links,
                "zone_steps_per_s": zones * done / wall if wall > 0 else float("nan"),
                "kinetic_energy": self.energy[0], "internal_energy": self.energy[1],
                "external_work": self.energy[2], "stopped": stopped,
                "last_checkpoint": self.last_checkpoint[1] if self.last_checkpoint else None,
                **comm}

    def _measure_balance(self):
        """Record the load imbalance since the last measurement: the largest rank's compute
        time (step wall time outside communication) over the mean, and the same ratio of
        the cost estimate that the automata re-cut uses (engine.rebalance) (collective)."""
        mine = self.stepper.compute_s - self._balance_last
        self._balance_last = self.stepper.compute_s
        self._balance_step = self.step
        times = self.world.allgather(mine)
        mean = sum(times) / len(times)
        est = self.rebalancer.estimate() if self.m.mca is not None else None
        est = float(est.max() / est.mean()) if est is not None and est.mean() > 0 else 1.0
        if mean > 0:
            self.balance.append((self.step, max(times) / mean, est))
        if len(self.balance) > BALANCE_RECORDS:
            self.balance = self.balance[::2]

    def _step_split(self, loop_s):
        """Where the loop's wall time went on each rank (compiled several-rank path; None
        otherwise): the compiled blocks (their number and seconds), the seconds waiting in
        each exchange of the step (jitcomm.SLOTS), in the blocks' compute (the rest of
        them) and in Python between the blocks (the loop's wall less the blocks)
        (collective)."""
        st = self.stepper
        if st.exchange_s is None or st.path != "compiled":
            return None
        from hpc_mca.parallel import jitcomm as J
        mine = {"blocks": st.blocks, "block_s": st.block_s, "python_s": loop_s - st.block_s,
                "compute_s": st.block_s - float(st.exchange_s.sum()),
                "exchange_s": dict(zip(J.SLOTS, map(float, st.exchange_s)))}
        return self.world.allgather(mine)

    def _traffic_summary(self, steps):
        """Messages and bytes per step by kind (the busiest rank's, and the mean over ranks)
        and the time in communication calls (collective)."""
        counts = self.world.allgather(self.world.traffic.snapshot())
        secs = self.world.allgather(self.world.traffic.seconds -
                                    getattr(self, "_comm_s0", 0.0))
        steps = max(steps, 1)
        kinds = sorted({k for c in counts for k in c})
        out = {}
        for k in kinds:
            msgs = [c.get(k, [0, 0])[0] / steps for c in counts]
            nbytes = [c.get(k, [0, 0])[1] / steps for c in counts]
            out[k] = {"messages_per_step_max": max(msgs),
                      "messages_per_step_mean": sum(msgs) / len(msgs),
                      "bytes_per_step_max": max(nbytes),
                      "bytes_per_step_mean": sum(nbytes) / len(nbytes)}
        return {"traffic": out, "comm_s_per_rank": secs}

    def advance(self):
        """One step (collective); for tests and tools that step by hand."""
        K_save = self.clk[S.C_STOP_STEP]
        self.clk[S.C_STOP_STEP] = self.step + 1
        self.samples.n = 0
        self.stepper.block(1, self.clk, self.samples)
        self.clk[S.C_STOP_STEP] = K_save
        self._drain_samples()
        self._drain_energy()
        status = int(self.stepper.report[S.R_STATUS])
        if status in (S.ST_ZONE, S.ST_OVERLAP, S.ST_COLLAPSE):
            self._fail(status)
        if status == S.ST_ENERGY:
            self._check_energy(self.stepper.report[S.R_KE], self.stepper.report[S.R_IE])

    def _drain_samples(self):
        """Hand the block's samples to the recorder (with the friction measures and, for the
        sample that closed the block, the QFL thickness when due)."""
        b = self.samples
        if b.n == 0 or self.recorder is None:
            b.n = 0
            b.terms = []
            return
        fr = self.m.friction
        n = b.n
        extra = np.full((n, self.recorder.n_extras), np.nan)
        extra[:, self._vt_col] = b.t[:n] - 0.5 * b.dt[:n]
        if fr is not None:
            if self.stepper.fused:
                for k in range(n):
                    fr.add_values(b.fric[k, 0], b.fric[k, 1], int(b.fric[k, 2]),
                                  int(b.fric[k, 3]))
                if fr.qfl_due(self.sample_index(int(b.step[n - 1]))):
                    b.qfl[n - 1] = fr.qfl_thickness()
            else:
                for k in range(n):
                    fr.add_pending(b.terms[k])
            extra[:, self._qfl_col] = b.qfl[:n]
        self.recorder.record_block(b.t[:n], b.step[:n], b.values[:n], extra)
        b.qfl[:b.n] = np.nan
        b.terms = []
        b.n = 0

    # -- failures ------------------------------------------------------------------------------------
    def _fail(self, status):
        """Stop on a numerical failure with a message naming where (collective)."""
        st = self.stepper
        rep = st.report
        grid = self.m.grid
        mine = None
        if status == S.ST_ZONE:
            if rep[S.R_ZONE_CODE] != 0:
                p, k, j = int(rep[S.R_ZONE_P]), int(rep[S.R_ZONE_K]), int(rep[S.R_ZONE_J])
                code = int(rep[S.R_ZONE_CODE])
                what = "inverted (non-positive area)" if code == L.ERR_INVERTED \
                    else "non-finite"
                mine = (f"{what} zone: {grid.describe_zone(p, k, j)} at step {self.step} "
                        f"(t = {self.t:.6g} s); the time step or the deformation is beyond "
                        "what the grid can follow")
                if linear_error_text(code):        # a linear zone out of its range
                    mine = (f"{linear_error_text(code)}: {grid.describe_zone(p, k, j)} at "
                            f"step {self.step} (t = {self.t:.6g} s); use model = "
                            "\"lagrangian\" for the block that holds it")
            msgs = [m for m in self.world.allgather(mine) if m]
            raise SimulationError(msgs[0])
        if status == S.ST_OVERLAP:
            mca = self.m.mca
            if rep[S.R_BAD_PAIR] >= 0:
                mine = _overlap_message(mca, int(rep[S.R_BAD_PAIR]), self.step)
            elif mca.error is not None:
                mine = mca.error
            msgs = [m for m in self.world.allgather(mine) if m]
            raise SimulationError(f"{msgs[0]} (t = {self.t:.6g} s): automata overlap beyond "
                                  "the physical limit; the loading or the time step is too "
                                  "large")
        dt_local = rep[S.R_DT_LOCAL]
        dt_stable = self.clk[S.C_DT_STABLE]
        if dt_local <= dt_stable * (1 + 1e-12) and np.isfinite(dt_local):
            p, k, j = int(rep[S.R_DTMIN_P]), int(rep[S.R_DTMIN_K]), int(rep[S.R_DTMIN_J])
            eps = grid.parts[p].zones[L.Z_EPSP, k, j]
            mine = f"{grid.describe_zone(p, k, j)}, equivalent plastic strain {eps:.3g}"
        msgs = [m for m in self.world.allgather(mine) if m]
        raise SimulationError(
            f"grid too distorted at step {self.step} (t = {self.t:.6g} s): the stable time "
            f"step fell to {dt_stable / self.clk[S.C_DT_GRID0]:.1%} of the initial one at "
            f"{msgs[0] if msgs else 'an unknown zone'}; the zones are sheared into needles "
            "(a Lagrangian grid cannot follow this deformation: model the region with "
            "automata)")

    def _check_energy(self, ke_local, ie_local, test=True):
        """Global energies at t^n and the energy-growth blow-up test (collective).

        At a check step (``test``) the energies are those of t^n of the step just taken
        (recorded with that step's n and t^n); ``test=False`` only records them at the end
        (the kinetic and internal energies are then half a step apart, so they are no test
        of the scheme)."""
        ke, ie, w = self.world.sum_array([ke_local, ie_local, self.work])
        if test:
            step, t = self.step - 1, self.t - self.clk[S.C_DT_PREV]
        else:
            step, t = self.step, self.t
        self._energy_record(step, t, ke, ie, w, S.energy_check(self.clk, ke, ie, w, test))

    def _energy_record(self, step, t, ke, ie, w, code):
        """Keep the global energies of a check (step n, t^n; J/m) and stop on a failed
        test (code: engine.stages.E_*)."""
        self.energy = (ke, ie, w)
        self.energy_history.append((step, t, ke, ie, w))
        if code == S.E_NONFINITE:
            raise SimulationError(f"non-finite energy at step {self.step} (t = {self.t:.6g} s): "
                                  "numerical blow-up")
        if code == S.E_GROWTH:
            total = ke + ie
            created = total - w - self.e0
            scale = max(self.e_max, self.w_max, self.e_floor)
            raise SimulationError(
                f"energy growth at step {self.step} (t = {self.t:.6g} s): total energy "
                f"{total:.4g} J/m exceeds the work done on the body {w:.4g} J/m by "
                f"{created / scale:.0%}; the explicit scheme is unstable (reduce "
                "time.courant)")

    def _drain_energy(self):
        """The energy checks of the block just taken (compiled paths: summed and tested
        there); raises where the last one failed."""
        rep = self.stepper.report
        n = int(rep[S.R_NENERGY])
        rep[S.R_NENERGY] = 0.0
        rec = self.samples.energy
        for k in range(n):
            code = int(rep[S.R_E_FAIL]) if k == n - 1 else S.E_OK
            self._energy_record(int(rec[k, S.E_STEP]), float(rec[k, S.E_T]),
                                float(rec[k, S.E_KE]), float(rec[k, S.E_IE]),
                                float(rec[k, S.E_W]), code)

    def _maybe_fault(self):
        """Fault injection of the test-suite: HPC_MCA_FAULT = "RANK:STEP" raises on that rank
        at that step, "kill:RANK:STEP" kills it with SIGKILL, "killckpt:RANK:STEP" kills it in
        the middle of that step's checkpoint write."""
        f = self._fault
        if f is None or f[0] == "killckpt" or (f[1], f[2]) != (self.world.rank, self.step):
            return
        if f[0] == "kill":
            import signal
            os.kill(os.getpid(), signal.SIGKILL)
        raise RuntimeError(f"injected fault on rank {self.world.rank} at step {self.step}")

    # -- output ---------------------------------------------------------------------------------------
    def save_snapshot(self):
        """Write a field snapshot of the whole domain (collective: rank 0 writes what the
        ranks bring it one bounded range at a time, io.snapshots.SnapshotSource)."""
        from hpc_mca.io.snapshots import snapshot_path, write_snapshot

        meta = {"time": self.t, "step": self.step, "job_name": self.job.name,
                "geoms": self.m.grid.geoms, "job": self.job}
        if self.m.friction is not None:           # the automata's own fields
            meta["contact_side"] = meta["anchor"] = True
        write_snapshot(snapshot_path(self.out_dir, self.step), self.snapshot_source(meta),
                       meta)

    def snapshot_source(self, meta):
        """This rank's rows of a snapshot: its owned grid columns, automata and pairs, and
        the body each owned automaton is linked to (collective)."""
        from hpc_mca.io.snapshots import SnapshotSource

        grid = []
        for (start, nd, zn), g in zip(self.m.grid.owned_state(), self.m.grid.geoms):
            cols = (start + np.arange(len(nd))) % g.n_node_cols
            z = cols < g.nxz
            grid.append((cols, nd, cols[z], zn[z]))
        auto = pairs = None
        mca = self.m.mca
        if mca is not None:
            from hpc_mca.engine.bodies import linked_body_ranks

            a, p = mca.sys.a, mca.sys.p
            n = mca.n_owned
            auto = {k: a[k][:n] for k in ("gid", "x", "y", "vx", "vy", "d", "sint", "smean",
                                           "mat", "coupled", "contact_side", "anchor")}
            auto["linked_to"] = linked_body_ranks(
                self.world, mca, bodies=self.m.friction is not None).astype(np.int32)
            own = (p["i"] < n) & (p["state"] != NEAR)
            pairs = {k: p[k][own] for k in ("gid_i", "gid_j", "state")}
        return SnapshotSource(self.world, self.m.grid.geoms, grid, auto, pairs)

    def state_attrs(self, n_records):
        """File attributes that describe the run state (identical on all ranks)."""
        ke, ie, w = self.energy
        attrs = {
            "state_format_version": FORMAT_VERSION,
            "code_version": __version__,
            "step": self.step,
            "time": self.t,
            "dt_prev": float(self.clk[S.C_DT_PREV]),
            "dt_stable": float(self.clk[S.C_DT_STABLE]),
            "e0": float(self.e0 if self.e0 is not None else np.nan),
            "e_max": float(self.e_max),
            "w_max": float(self.w_max),
            "work_total": float(self.world.sum_array([self.work])[0]),
            "sensor_records": int(n_records),
            "nprocs": int(self.world.size),
            "job_name": self.job.name,
            "job_text": self.job.text,
            "next_time_checkpoint": float(self.checkpoints.next_time),
        }
        if self.m.mca is None:
            attrs.update({"links_broken": 0, "links_welded": 0})
        for _, part in self.m.state_parts():
            attrs.update(part.state_attrs())
        return attrs

    def save_checkpoint(self):
        """Write a checkpoint of the present state (collective); keep the newest K."""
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
        datasets = {}
        for _, part in self.m.state_parts():
            datasets.update(part.datasets())
        hook = None
        f = self._fault
        if f is not None and f[0] == "killckpt" and (f[1], f[2]) == (self.world.rank,
                                                                    self.step):
            import signal
            hook = lambda: os.kill(os.getpid(), signal.SIGKILL)      # noqa: E731
        info = write_checkpoint(path, getattr(self.world, "comm", None),
                                self.state_attrs(n_records), datasets,
                                method=self.ckpt.method, fault_hook=hook)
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
        from hpc_mca.engine.checkpointing import RestartError, check_compatible
        from hpc_mca.io.checkpoint import read_checkpoint

        comm = getattr(self.world, "comm", None)
        attrs, _ = read_checkpoint(path, comm, select={}, verify=True, others=False)
        version = attrs.get("state_format_version")
        if not isinstance(version, (int, np.integer)) or int(version) not in RESTART_VERSIONS:
            raise RestartError(f"{path}: checkpoint state format version {version} is not one "
                               f"this code restarts from "
                               f"({', '.join(map(str, RESTART_VERSIONS))})")
        warnings = []
        changed = check_compatible(path, str(attrs["job_text"]), self.job.text, allow_change,
                                   warnings=warnings)
        for w in warnings:
            self.log(f"warning: {w}")
        if changed:
            self.log(f"restart: job keys changed since the checkpoint: {', '.join(changed)}")

        def read(select):
            return read_checkpoint(path, comm, select=select, verify=False, others=False)

        self.m.grid.restore(read)
        if self.m.mca is not None:
            fill = None
            if int(version) == 1:
                from hpc_mca.scenes.strip_automata import lattice_fields
                fill = lattice_fields(self.job, self.m.grid.geoms)
                self.log("restart: checkpoint state format 1, contact_side/anchor taken from "
                         "the job's lattice")
            self.m.mca.restore(read, attrs, fill)
            self.stepper.rebuild_pending = False
        self.stepper.bind()
        c = self.clk
        c[S.C_STEP] = int(attrs["step"])
        c[S.C_T] = float(attrs["time"])
        c[S.C_DT_PREV] = float(attrs["dt_prev"])
        c[S.C_DT_STABLE] = float(attrs["dt_stable"])
        c[S.C_E0] = float(attrs["e0"])
        c[S.C_E_MAX] = float(attrs["e_max"])
        c[S.C_W_MAX] = float(attrs["w_max"])
        c[S.C_WORK] = float(attrs["work_total"]) if self.world.rank == 0 else 0.0
        self.checkpoints.restart_at(self.t, float(attrs["next_time_checkpoint"]))
        self.snapshots.restart_at(self.t)
        self.last_checkpoint = (self.step, path)
        self.log(f"restart from {path}: step {self.step}, t = {self.t:.6e} s "
                 f"(written on {int(attrs['nprocs'])} rank(s), now {self.world.size})")
        return int(attrs["sensor_records"])

    def close(self):
        self.m.release()
        if self.recorder is not None and self.recorder.writer is not None:
            w = self.recorder.writer
            if self.provenance and getattr(w, "ds", None) is not None and w.ds.isopen():
                for k, v in self.provenance.items():
                    w.ds.setncattr(f"run_{k}", str(v))
            w.close()

    # -- state in global index order ----------------------------------------------------------------
    def gather_state(self):
        """Global node and zone arrays of every part on rank 0 (None elsewhere).

        Returns a dict ``{"part<p>_nodes": (n_node_cols, ny+1, NODE_NF),
        "part<p>_zones": (nxz, ny, ZONE_NF)}`` in global column order, independent of
        the decomposition (used by dumps, snapshots and the rank-count determinism tests),
        and the automata and their pairs (``mca_a_*`` by gid, ``mca_p_*`` in (gid_i, gid_j)
        order, linked and contact pairs only).
        """
        out = {}
        grid = self.m.grid
        pieces_all = self.world.gather(grid.owned_state(), root=0)
        if self.world.rank == 0:
            for p, g in enumerate(grid.geoms):
                nodes = np.zeros((g.n_node_cols, g.ny + 1, L.NODE_NF))
                zones = np.zeros((g.n_node_cols, g.ny, L.ZONE_NF))
                for pieces in pieces_all:
                    start, nd, zn = pieces[p]
                    cols = (start + np.arange(len(nd))) % g.n_node_cols
                    nodes[cols] = nd
                    zones[cols] = zn
                out[f"part{p}_nodes"] = nodes
                out[f"part{p}_zones"] = zones[:g.nxz]
        mca = self.m.mca
        if mca is not None:
            pieces = self.world.gather(mca.owned_state(), root=0)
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


def roundoff_energy(job):
    """Energy (J/m) of a strain of one rounding error of the largest coordinate over the
    smallest cell, eps |x|_max / cell_min, in the stiffest material over the whole domain.

    Positions are absolute coordinates, so every position the code computes (an automaton
    placed between two interface nodes, a lattice site) carries an error of ~eps |x|; over a
    cell that is a strain. A run that starts at rest holds energies of this size that the
    energy test must not call a blow-up: a plane-wave job at rest with automata of h/3 at an
    interface 0.2 m from the origin (estimate 1.6e-17 J/m) holds 1.5e-20 J/m after 50 steps
    and 6e-17 J/m after 2750, growing as t^2.4 (a steady residual force, not an exponential
    instability). A real blow-up grows exponentially and passes ENERGY_FLOOR_FACTOR times
    this estimate within a few dozen steps; every loaded run's work exceeds it by far.
    """
    x0, x1, y0, y1 = job.bounds
    reach = max(abs(x0), abs(x1), abs(y0), abs(y1), x1 - x0, y1 - y0)
    cell = min(b.cell for b in job.blocks)
    modulus = max(m.young * (1 - m.poisson) / ((1 + m.poisson) * (1 - 2 * m.poisson))
                  for m in job.materials)                  # P-wave modulus, Pa
    strain = np.finfo(float).eps * reach / cell
    return 0.5 * modulus * strain ** 2 * (x1 - x0) * (y1 - y0)


def _overlap_message(mca, bad, step):
    """The overlap error of local pair ``bad`` (r at t^n, the smallest (gid_i, gid_j))."""
    s = mca.sys
    p, a = s.p, s.a
    i, j = p["i"][bad], p["j"][bad]
    lim = 0.5 * (s.mt.overlap_frac[a["mat"][i]] + s.mt.overlap_frac[a["mat"][j]]) \
        * (p["q0_ij"][bad] + p["q0_ji"][bad])
    return (f"automata {int(p['gid_i'][bad])} and {int(p['gid_j'][bad])} overlap: "
            f"r = {float(p['r_prev'][bad]):.6g} < {lim:.6g} at step {step - 1}")


def _parse_fault(text):
    if not text:
        return None
    parts = text.split(":")
    kind = parts[0] if parts[0] in ("kill", "killckpt") else "raise"
    nums = [int(v) for v in parts[-2:]]
    return (kind, nums[0], nums[1])
