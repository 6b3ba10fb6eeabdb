"""The coupled step of one rank: the compiled stages and the exchanges between them.

:class:`Stepper` holds the kernel arguments of the model's parts (rebuilt only when a part's
arrays change) and advances the run:

* on one rank without sub-steps, :meth:`Stepper.block` runs up to K whole steps in one
  compiled call (:func:`hpc_mca.engine.stages.run_block`);
* on several ranks without sub-steps, :meth:`Stepper.block` runs up to K whole steps in one
  compiled call too (:func:`hpc_mca.engine.rank_block.run_block_ranks`): the stages with
  the ghost exchanges between them (MPI from compiled code, :mod:`hpc_mca.parallel.jitcomm`) and one
  reduction per step (the next stable step and every rank's flags, :class:`StepReport`);
* with sub-steps, or where the compiled exchanges cannot be used (or are switched off by
  ``HPC_MCA_STAGED=1`` in the environment), :meth:`Stepper.block` runs :meth:`Stepper.step`
  K times: the same stages, exchanges and reduction called one by one from Python.

All paths call the same compiled stages in the same order, so a run is bitwise the same on
any number of ranks and on either several-rank path. The loop around it (schedules, output, checkpoints) is
:mod:`hpc_mca.engine.runner`.
"""
import os
from dataclasses import dataclass
from time import perf_counter

import numpy as np

from hpc_mca.engine import stages as S
from hpc_mca.mca import kernels as MK


@dataclass
class StepReport:
    """What the ranks agree on after a step (one reduction)."""
    dt_stable: float          # the next stable step of the grid (before the Courant factor), s
    zone_failed: bool         # some rank met an inverted or non-finite zone
    stop: bool                # some rank was asked to stop (signal, wall time)
    wall_checkpoint: bool     # the wall-clock checkpoint cadence is due
    rebuild: bool             # the automata's neighbour lists are stale
    mca_failed: bool          # some rank met overlapping automata (or a lost band foot)
    follow: bool = False      # a hand-over check step where some rank's columns may move


STAGED_ENV = "HPC_MCA_STAGED"     # "1": several ranks step through Stepper.step (Python)


def step_size(courant, dt_stable, dt_mca, substeps):
    """The time step of a run, s: C min(dt_grid, substeps dt_mca) (dt_grid, dt_mca: the
    stable steps of the grid and the automata before the Courant factor; inf if absent).
    ``hpc-mca check`` and the run use this one formula."""
    return courant * min(dt_stable, substeps * dt_mca)


class Stepper:
    """Advances a :class:`~hpc_mca.scenes.assemble.Model` (collective on every rank)."""

    def __init__(self, model):
        self.m = model
        self.world = model.world
        self.substeps = model.job.mca.substeps
        self.fused = self.world.size == 1 and self.substeps == 1
        # several ranks: K steps in one compiled call unless sub-steps or the user say not
        self.compiled_ranks = (self.world.size > 1 and self.substeps == 1 and
                               os.environ.get(STAGED_ENV, "") != "1")
        self._plans = None               # jitcomm plans of the compiled several-rank block
        self.rebuild_pending = False
        self.report = np.zeros(S.R_N)
        self.err = np.zeros(5, dtype=np.int64)
        self._keys = None
        self.stop_flag = False          # set on this rank (signal, wall guard)
        self.wall_checkpoint_flag = False
        self.poll = None                # callable polled before every staged step (rank 0)
        self.stop_source = None         # callable: whether this rank was asked to stop
        self.last = None                # StepReport of the last staged step
        self.compute_s = 0.0            # wall seconds of staged steps outside communication
        self.block_s = 0.0              # wall seconds in compiled several-rank blocks
        self.blocks = 0                 # and their number (returns to Python)
        self.exchange_s = None          # their seconds in each exchange (jitcomm.SLOTS)
        self._collapsed = False
        self._checked = False
        self.bind()
        if self.world.size > 1:
            # every rank on the same path (their blocks must end at the same steps); on both
            # paths, so that they count the same messages
            ok = self.world.min_array([0.0 if self.compiled_ranks and self._plans is None
                                       else 1.0])[0]
            self.compiled_ranks = self.compiled_ranks and ok > 0.0
            self._plans = self._plans if self.compiled_ranks else None

    @property
    def path(self):
        """How blocks are stepped: "fused" (one rank), "compiled" (several ranks, K steps
        in one call) or "staged" (Stepper.step from Python)."""
        if self.fused:
            return "fused"
        return "compiled" if self.compiled_ranks and self._plans is not None else "staged"

    # -- kernel arguments ------------------------------------------------------------------------
    def bind(self):
        """(Re)build the kernel arguments whose parts' arrays changed."""
        m = self.m
        keys = (m.grid.version, m.mca.version if m.mca is not None else None,
                m.mca.pairs_version if m.mca is not None else None)
        if keys == self._keys:
            return
        if self._keys is not None and keys[:2] == self._keys[:2]:
            # only the pair list changed (a neighbour rebuild that kept every automaton
            # where it was): nothing that maps automata or grid nodes is rebound
            self._keys = keys
            self.MCA = m.mca.bundle()
            if self.compiled_ranks:
                self._size_terms()
            return
        self._keys = keys
        self.GRID = m.grid.bundle()
        self.GNUM = m.grid.numerics()
        self.GBC = m.grid.bc
        self.H = m.histories_arrays
        if m.mca is not None:
            mca = m.mca
            self.MCA = mca.bundle()
            self.MX = mca.extras(advance_coupled=self.substeps > 1)
            self.MBC = mca.bc.bundle
            self.BAND = m.band.bundle(mca) if m.band is not None else m.empty_band
            self.CPL = m.coupling.bundle(m.grid, mca) if m.coupling is not None \
                else m.empty_cpl
            n_own = mca.n_owned
        else:
            self.MCA, self.MX, self.MBC = m.empty_mca
            self.BAND = m.empty_band
            self.CPL = m.empty_cpl
            n_own = 0
        if m.absorbers is not None:
            bands = m.absorbers.bands(m.grid.geoms)
            sizes = [2 * (m.grid.parts[b[0]].n_owned + 2) * (b[2] - b[1]) for b in bands]
            off = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64) if sizes \
                else np.zeros(0, np.int64)
            self.ABS = m.absorbers.args() + (bands, np.zeros(int(sum(sizes))), off,
                                             np.zeros((n_own, 2)))
        else:
            self.ABS = m.empty_abs
        self.SENS = m.sensors.bundle(m.grid, m.mca)
        self.XH = m.grid.halo_bundle()
        self._XF = (m.mca.descriptor("forces") if m.mca is not None
                    else (np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros((0, 2)), 0))
        # the contact side of the local automata (their own field, bound with MCA) and the
        # number of automata of the job (> 0: friction measured)
        self.FR = (m.mca.sys.a["contact_side"], m.friction.n_total) \
            if m.friction is not None else (np.zeros(0, np.int8), 0)
        if self.compiled_ranks:
            self._bind_plans()

    def _bind_plans(self):
        """Exchange descriptors and jitcomm plans of the compiled several-rank block (None
        where an exchange cannot be compiled at the start: then every rank takes the staged
        path; a PlanError at a later rebuild is raised: the paths end blocks at other steps,
        so the ranks must not mix them)."""
        from hpc_mca.engine import rank_block as RB
        from hpc_mca.parallel import jitcomm as J

        m = self.m

        def plan(triple):
            return J.plan_of(*triple) if triple is not None else J.empty_plan()

        def empty(nf):
            n = m.mca.n_owned if m.mca is not None else 0
            return (np.zeros(0, np.int64), np.zeros((0, nf)), np.zeros((0, nf)), n)
        try:
            J.calls()           # an MPI whose handles they cannot take: the staged path
            if m.mca is not None:
                mca = m.mca
                X = {w: mca.descriptor(w) for w in ("kinematics", "mean_stress", "stress")}
                X["forces"] = self._XF
                X["velocities"] = mca.descriptor("velocities") if self.MX[4] else empty(2)
                P = {w: plan(mca.exchange_plan(w)) for w in X
                     if w != "velocities" or self.MX[4]}
                P.setdefault("velocities", J.empty_plan())
            else:
                X = {"kinematics": empty(6), "velocities": empty(2), "mean_stress": empty(2),
                     "stress": empty(8), "forces": self._XF}
                P = {w: J.empty_plan() for w in X}
            order = ("kinematics", "velocities", "mean_stress", "stress", "forces")
            self._plans = (tuple(X[w] for w in order),
                           tuple(P[w] for w in order) + (plan(m.grid.halo_exchange()),))
        except J.PlanError:
            if self._plans is not None:
                raise
            self._plans = None
        if self._plans is not None and getattr(self, "_counters", None) is None:
            self._traffic, self._seconds = J.new_counters()
            self.exchange_s = np.zeros(J.N_SLOTS)
            self._flags = np.zeros(3)
            self._red = np.zeros(RB.RED_N)
            self._counters = True
        self._size_terms()

    def _size_terms(self):
        """Bound the friction terms of a sample by the present pairs; the term buffers are
        sized for the next block (_rank_block_args)."""
        self._terms_bound = self._contact_pairs() if self.m.friction is not None else 0
        self._t_key = None

    def _contact_pairs(self):
        """The most friction pair terms one sample can give on this rank until the next
        rebuild: the owned pairs whose members started on opposite sides of the contact
        surface (engine.stages.contact_terms takes those that are still active)."""
        P = self.MCA[1]
        pi, pj = P[0], P[1]
        own = pi < self.MX[1]
        side = self.FR[0]
        si = side[pi[own]]
        sj = side[pj[own]]
        return int(np.count_nonzero((si >= 0) & (sj >= 0) & (si != sj)))

    # -- one rank: K steps compiled ----------------------------------------------------------------
    def block(self, K, clk, samples):
        """Up to K steps (collective). samples: the SampleBuffer of the block (fused path)
        or None. Returns the number of steps taken; self.report holds why it returned."""
        if self.rebuild_pending:
            self.m.mca.refresh_neighbours()
            self.rebuild_pending = False
        self.bind()
        if not self.fused:
            if self.compiled_ranks and self._plans is not None:
                return self._compiled_block(K, clk, samples)
            return self._staged_block(K, clk, samples)
        b = samples
        done = S.run_block(K, clk, self.report, self.err, self.GRID, self.GNUM, self.GBC,
                           self.H, self.CPL, self.ABS, self.m.mca is not None, self.MCA,
                           self.MX, self.MBC, self.BAND, self.SENS, self.FR, b.values, b.t,
                           b.step, b.dt, b.fric, b.energy)
        b.n = int(self.report[S.R_NSAMPLES])
        if self.report[S.R_STATUS] == S.ST_REBUILD:
            self.rebuild_pending = True
        return done

    # -- P ranks: K steps compiled, with the exchanges ----------------------------------------------
    def _rank_block_args(self, samples):
        """The arguments of rank_block.run_block_ranks after (K, clk, report)."""
        from hpc_mca.parallel import jitcomm as J

        m = self.m
        (XK, XV, XD, XS, XF), (PK, PV, PD, PS, PF, PH) = self._plans
        cap = samples.values.shape[0]
        if getattr(self, "_t_ptr", None) is None or self._t_ptr.shape[0] != cap + 1:
            self._t_ptr = np.zeros(cap + 1, np.int64)
            self._s_ev = np.zeros((cap, 2))
        if self._t_key is None:
            # room for every sample of the block: a block must not end at a step where the
            # other ranks' blocks go on (run_block_ranks also ends it when the room left is
            # under the pairs held; with this size that never happens)
            n = cap * self._terms_bound + (self.MCA[1][0].shape[0] if m.friction is not None else 0)
            self._t_key = np.zeros(n, np.int64)
            self._t_fx = np.zeros(n)
            self._t_fy = np.zeros(n)
        coupled = m.mca is not None and m.coupling is not None
        follow = m.follow_interval if m.grid_follow else 0
        return (self.err, self._flags, self._red, self.GRID, self.GNUM, self.GBC, self.H,
                self.CPL, self.ABS, m.mca is not None, coupled, self.MCA, self.MX, self.MBC,
                self.BAND, self.SENS, self.FR, XK, XV, XD, XS, XF, self.XH, PK, PV,
                PD, PS, PF, PH, self._traffic, self._seconds, J.OP_MIN, J.OP_SUM, J.calls(),
                follow, self._follow_strip(), True,
                samples.values, samples.t, samples.step, samples.dt, self._s_ev,
                self._t_key, self._t_fx, self._t_fy, self._t_ptr, samples.energy)

    def warm_up(self, clk, samples):
        """Compile the several-rank block now (K = 0: runs nothing, sends nothing)."""
        if self.compiled_ranks and self._plans is not None:
            from hpc_mca.engine import rank_block as RB
            from hpc_mca.jit import is_cached

            args = self._rank_block_args(samples)
            report = self.report.copy()
            # a cached block holds its callees' code: then nothing to compile (loading the
            # shares would cost ~85 ms per start); every rank still meets the barrier, so
            # ranks that see the cache differently cannot deadlock
            cached = is_cached(RB.run_block_ranks, (0, clk, report) + args)
            self._share_compilation(clk, samples, compile_share=not cached)
            RB.run_block_ranks(0, clk.copy(), report, *args)

    def _block_callees(self, clk, samples):
        """The largest calls of the several-rank block: (compiled function, arguments of the
        types the block passes, cold compilation s on one core measured 2026-12-18); ~2/3
        of the block's compilation. After _rank_block_args (the sample buffers)."""
        from hpc_mca.engine import rank_block as RB

        dt, t = float(clk[S.C_DT_PREV]), float(clk[S.C_T])
        calls = [(S.grid_zones, (self.GRID, self.GNUM, dt, self.err, self.report), 20.0),
                 (RB._sample, (clk, self.report, self.GRID, self.SENS, self.MCA, self.MX,
                               self.FR, samples.values, samples.t, samples.step, samples.dt,
                               self._s_ev, self._t_key, self._t_fx, self._t_fy, self._t_ptr),
                  6.0),
                 (S.grid_nodes, (self.GRID, self.GBC, self.H, self.CPL, self.ABS, t, dt, dt),
                  4.0)]
        if self.m.mca is not None:
            A, P, C, M, B = self.MCA
            MX, n = self.MX, self.MX[1]
            calls += [(MK.stage_kinematics_mean, (A, P, C, M, B, dt, n), 7.5),
                      (MK.stage_pair_stress, (A, P, C, M, n), 6.0),
                      (MK.stage_pair_stress_forces, (A, P, C, M, n), 8.0),
                      (MK.stage_fracture_forces, (A, P, C, M, dt, n, MX[2], MX[5]), 6.5),
                      (S.mca_integrate, (self.MCA, MX, self.MBC, self.ABS, self.BAND, self.H,
                                         dt, t), 6.0),
                      (S.mca_boundary_forces, (self.MBC, self.H, A, t), 2.4),
                      (S.drive_coupled, (self.GRID, self.CPL, A), 2.6),
                      (S.coupling_forces, (self.GRID, self.CPL, A), 1.7)]
        return calls

    def _share_compilation(self, clk, samples, compile_share=True):
        """Each rank compiles (or loads from numba's cache) its share of the block's largest
        callees, then all wait: the block's own compilation then loads the others' shares
        from the cache on disk instead of compiling all of them on every rank. Where a type
        differs from the block's, the block compiles that callee itself (same result, no
        gain)."""
        import numba

        world = self.world
        if not compile_share:
            world.barrier()
            return
        calls = sorted(self._block_callees(clk, samples), key=lambda c: -c[2])
        load = [0.0] * world.size
        for func, args, cost in calls:          # largest first, to the least loaded rank
            r = load.index(min(load))
            load[r] += cost
            if r == world.rank:
                func.compile(tuple(numba.typeof(a) for a in args))
        world.barrier()

    def _compiled_block(self, K, clk, samples):
        """Up to K steps in one compiled call (collective), then what the staged path does
        between its steps in Python: the samples' friction terms and QFL, the column
        hand-over (see Stepper._after_step)."""
        from hpc_mca.engine import rank_block as RB
        from hpc_mca.parallel import jitcomm as J

        m = self.m
        if self.poll is not None:
            self.poll()
        if self.stop_source is not None and self.stop_source():
            self.stop_flag = True
        fl = self._flags
        fl[RB.F_STOP] = float(self.stop_flag)
        fl[RB.F_WALL] = float(self.wall_checkpoint_flag)
        fl[RB.F_MCA_ERR] = float(m.mca is not None and m.mca.error is not None)
        t0 = perf_counter()
        done = RB.run_block_ranks(K, clk, self.report, *self._rank_block_args(samples))
        wall = perf_counter() - t0
        self.compute_s += wall - float(self._seconds.sum())
        self.block_s += wall
        self.blocks += 1
        J.add_counters(self.world.traffic, self._traffic, self._seconds, self.exchange_s)
        self.wall_checkpoint_flag = False
        n = int(self.report[S.R_NSAMPLES])
        samples.n = n
        if done == 0:
            return 0
        red = self._red
        self.last = StepReport(dt_stable=float(red[RB.RED_DT]), zone_failed=red[RB.RED_ZONE] < 0,
                               stop=red[RB.RED_STOP] < 0, wall_checkpoint=red[RB.RED_WALL] < 0,
                               rebuild=-red[RB.RED_REBUILD] > 1.0,
                               mca_failed=red[RB.RED_MCA] < 0,
                               follow=red[RB.RED_FOLLOW] < 0)
        self.rebuild_pending = self.last.rebuild
        status = int(self.report[S.R_STATUS])
        fr = m.friction
        if fr is not None and n:
            # the samples' terms go to the recorder even when the block ends on a failure
            p, ev = self._t_ptr, self._s_ev
            samples.terms = [(self._t_key[p[k]:p[k + 1]].copy(),
                              self._t_fx[p[k]:p[k + 1]].copy(),
                              self._t_fy[p[k]:p[k + 1]].copy(), int(ev[k, 0]), int(ev[k, 1]))
                             for k in range(n)]
        if status in (S.ST_ZONE, S.ST_OVERLAP, S.ST_COLLAPSE, S.ST_ENERGY_FAILED):
            return done
        if fr is not None and n:
            # a sample with a QFL evaluation closes its block (Runner._block_limits)
            if samples.runner is not None and \
                    fr.qfl_due(samples.runner.sample_index(int(samples.step[n - 1]))):
                samples.qfl[n - 1] = fr.qfl_thickness()
        if self.last.follow:
            self._follow()
        return done

    def _follow_strip(self):
        """FOL of engine.stages.columns_may_move: this rank's grid strip."""
        from hpc_mca.grid.solver import HANDOVER_HYSTERESIS

        d, r = self.m.grid.decomp, self.world.rank
        return np.array([d.strip[r], d.strip[r + 1], d.strip[0], d.period or 0.0,
                         HANDOVER_HYSTERESIS])

    def _may_follow(self, clk):
        """Whether the step being taken ends on a hand-over check (the step counter is
        advanced after the reduction) and a column of this rank may move then."""
        m = self.m
        return bool(m.grid_follow and self.world.size > 1 and
                    (int(clk[S.C_STEP]) + 1) % m.follow_interval == 0 and
                    S.columns_may_move(self.GRID, self._follow_strip()))

    def _follow(self):
        """The column hand-over of a follow step (collective)."""
        m = self.m
        if m.grid.follow_positions() and m.mca is not None and m.coupling is not None:
            # coupled automata follow their columns to the new owners now, before the
            # next step drives them (every rank sees the same moved flag)
            m.mca.redistribute()
            self.rebuild_pending = False
        self.bind()

    # -- P ranks (or sub-steps): the stages with their exchanges ------------------------------------
    def _staged_block(self, K, clk, samples):
        self.report[S.R_STATUS] = S.ST_DONE
        self.report[S.R_NSAMPLES] = 0.0
        done = 0
        while done < K and not S.finished(clk):
            if self.rebuild_pending:
                self.m.mca.refresh_neighbours()
                self.rebuild_pending = False
                self.bind()
            if self.poll is not None:
                self.poll()
            if self.stop_source is not None and self.stop_source():
                self.stop_flag = True
            t0, c0 = perf_counter(), self.world.traffic.seconds
            rep = self.step(clk)
            self.compute_s += (perf_counter() - t0) - (self.world.traffic.seconds - c0)
            done += 1
            st = self._after_step(clk, rep, samples)
            if st != S.ST_DONE:
                self.report[S.R_STATUS] = st
                break
        return done

    def _after_step(self, clk, rep, samples):
        """The status of the step just taken (as run_block would give it) and its sample."""
        m = self.m
        if rep.zone_failed:
            return S.ST_ZONE
        if rep.mca_failed:
            return S.ST_OVERLAP
        if self._collapsed:
            return S.ST_COLLAPSE
        if samples is not None and clk[S.C_STEP] % clk[S.C_S_EVERY] == 0.0:
            samples.take_staged(self, clk)
        if rep.follow:
            self._follow()
        if rep.stop:
            return S.ST_STOP
        if self._checked:
            return S.ST_ENERGY
        if samples is not None and samples.full():
            return S.ST_SAMPLES
        if clk[S.C_T] >= clk[S.C_STOP_TIME] * (1.0 - 1e-12) or \
                clk[S.C_STEP] >= clk[S.C_STOP_STEP] or rep.wall_checkpoint:
            return S.ST_STOP
        return S.ST_DONE

    def _mca_stages(self, dt, t):
        """S1-S4 with the exchanges between them (ghost fields fresh for every stage): each
        compiled call unpacks the exchange before it and packs the one after it. Leaves the
        forces packed for the grid coupling (``forces`` exchange). Returns (ke, work, md2)."""
        mca = self.m.mca
        MCA, MX = self.MCA, self.MX
        XK, XD, XS, XF = (mca.descriptor(w) for w in ("kinematics", "mean_stress", "stress",
                                                       "forces"))
        S.pack_kinematics(MCA, XK)
        mca.transfer("kinematics")
        xin = XK
        if MX[4]:
            XV = mca.descriptor("velocities")
            S.staged_damping(MCA, MX, XK, XV, dt)
            mca.transfer("velocities")
            xin = XV
        bad = S.staged_kinematics(MCA, MX, self.MBC, self.H, xin, XD, dt, t, MX[4])
        if bad >= 0 and self.report[S.R_BAD_PAIR] < 0:
            self.report[S.R_BAD_PAIR] = bad
        mca.transfer("mean_stress")
        S.staged_pair_stress(MCA, MX, XD, XS)
        mca.transfer("stress")
        self._XF = XF
        return S.staged_finish(MCA, MX, self.MBC, self.ABS, self.BAND, self.H, XS, XF, dt, t)

    def _mca_substeps(self, dt, t, dt_v, check):
        """``substeps`` MCA steps of dts = dt/n_sub with the interface nodes sub-stepped with
        them (collective): each sub-step's force of the coupled automata acts on their nodes
        at its own time, the grid's force once at t^n, and the coupled automata follow the
        nodes (impulse multiple time stepping, :mod:`hpc_mca.coupling.substeps`). The forces
        left on the coupled automata make the grid's node update give each interface node its
        mean velocity over the step; the automaton on the node keeps the node's own velocity.
        The work of the loads on the interface (grid tractions on its nodes, tractions on the
        coupled automata) is counted with the sub-stepped velocities, here, not by the grid.
        Returns (kinetic energy at t^n of the free automata, work, md2 of the last sub-step);
        on check steps self._pe_tn is the automata's elastic energy at t^n."""
        from hpc_mca.coupling import substeps as SS

        m = self.m
        mca = m.mca
        n_sub = self.substeps
        dts = dt / n_sub
        tabs = self._substep_tables()
        a = mca.sys.a
        ke0 = 0.0
        work = 0.0
        md2 = 0.0
        if tabs is None:                   # no interface: plain sub-steps
            for s in range(n_sub):
                ke, w, md2 = self._mca_stages(dts, t + s * dts)
                work += w
                if s == 0:
                    ke0 = ke
                    if check:
                        self._pe_tn = S.mca_elastic_energy(self.MCA, mca.n_owned)
                if s < n_sub - 1 and self._stale(md2):
                    mca.redistribute()
                    self.bind()
            return ke0, work, md2
        # R^n from the grid nodes; the nodes' velocity is the one their automata kept
        v_dyn = np.stack([a["vx"][tabs.q_auto], a["vy"][tabs.q_auto]], axis=1)
        S.drive_coupled(self.GRID, self.CPL, self.MCA[0])
        a["vx"][tabs.q_auto] = v_dyn[:, 0]
        a["vy"][tabs.q_auto] = v_dyn[:, 1]
        mass, v_grid = SS.node_state(m.grid, tabs)
        f_grid, f_trac = SS.grid_forces(m.grid, tabs, self.H, t)
        v_bc = SS.prescribed_values(tabs, self.H, t + 0.5 * dt)
        x_start = np.stack([a["x"][tabs.q_auto], a["y"][tabs.q_auto]], axis=1)
        f_fast = np.zeros((tabs.n_nodes, 2))
        v_kick = np.zeros((tabs.n_nodes, 2))
        v_before = np.zeros((len(tabs.coupled_owned), 2))
        f_load = np.zeros((len(tabs.coupled_owned), 2))
        load_work = 0.0
        if self.world.size == 1:
            # one rank: the same sub-steps in one compiled call (between neighbour rebuilds)
            out = np.zeros(5)
            s0 = 0
            while True:
                s0 = SS.run_substeps(
                    s0, n_sub, dts, t, dt_v, check, mca.rebuild_threshold2(), self.GRID,
                    m.empty_cpl, self.MCA, self.MX, self.MBC, self.ABS, self.BAND, self.H,
                    self.report, tabs.q_auto, tabs.q_ptr, tabs.g_ai, tabs.g_w, tabs.q_presc,
                    tabs.f_ai, tabs.f_la, tabs.f_ra, tabs.f_xi, tabs.f_sx, tabs.coupled_owned,
                    mass, f_grid, v_bc, f_fast, v_before, f_load, v_kick, out)
                if s0 >= n_sub:
                    break
                a, tabs, (v_before, f_load) = self._substep_redistribute(tabs, v_before,
                                                                         f_load)
            ke0, work, md2, load_work = out[0], out[1], out[2], out[4]
            if check:
                self._pe_tn = out[3]
        else:
            for s in range(n_sub):
                self._place_between_nodes(tabs)
                if s > 0:
                    load_work += SS.load_work(tabs.coupled_owned, f_load, v_before, a["vx"],
                                              a["vy"], dts)
                else:
                    SS.take(tabs.coupled_owned, a["vx"], a["vy"], v_before)
                ke_c = SS.coupled_kinetic_energy(tabs.coupled_owned, a["mass"], a["vx"],
                                                 a["vy"]) if s == 0 else 0.0
                ke, w, md2 = self._mca_stages(dts, t + s * dts)
                work += w
                if s == 0:
                    ke0 = ke - ke_c
                    if check:
                        self._pe_tn = S.mca_elastic_energy(self.MCA, mca.n_owned)
                SS.take(tabs.coupled_owned, a["fx_ext"], a["fy_ext"], f_load)
                mca.exchange("forces")
                SS.gather_node_forces(tabs.q_ptr, tabs.g_ai, tabs.g_w, a["fx"], a["fy"],
                                      f_fast)
                SS.kick_nodes(tabs.q_auto, mass, f_grid, dt_v if s == 0 else 0.0, f_fast,
                              dts, tabs.q_presc, v_bc, a["x"], a["y"], a["vx"], a["vy"])
                if s == 0:
                    SS.take(tabs.q_auto, a["vx"], a["vy"], v_kick)
                if s < n_sub - 1 and self._stale(md2):
                    a, tabs, (v_before, f_load) = self._substep_redistribute(
                        tabs, v_before, f_load)
            self._place_between_nodes(tabs)
            load_work += SS.load_work(tabs.coupled_owned, f_load, v_before, a["vx"],
                                      a["vy"], dts)
        # the grid tractions on the interface nodes acted at t^n, between the velocities
        # around the kick then; the grid's node update will count them with the mean
        # velocities of the two steps around t^n: replace its count by this one
        x_end = np.stack([a["x"][tabs.q_auto], a["y"][tabs.q_auto]], axis=1)
        v_mean = (x_end - x_start) / dt
        work += load_work + 0.5 * dt_v * float(np.sum(f_trac * ((v_dyn + v_kick) -
                                                                (v_grid + v_mean))))
        # returned forces: none on the coupled automata but the one on each node, which
        # gets what gives its node the mean velocity v_mean over the step; no external
        # part (the loads' work is counted above)
        cpl = a["coupled"] != 0
        for k in ("fx", "fy", "fx_ext", "fy_ext"):
            a[k][cpl] = 0.0
        mca.exchange("forces")
        SS.returned_forces(tabs.q_auto, tabs.q_ptr, tabs.g_ai, tabs.g_w, mass, v_grid,
                           f_grid, x_end, x_start, dt, dt_v, a["fx"], a["fy"])
        return ke0, work, md2

    def _stale(self, md2):
        """Whether the neighbour lists went stale on some rank (collective)."""
        d2 = md2 / self.m.mca.rebuild_threshold2()
        return -self.world.min_array([-d2])[0] > 1.0

    def _substep_redistribute(self, tabs, *per_coupled):
        """Redistribute the automata within a grid step (collective); returns the new arrays,
        the new tables and the per-coupled-automaton rows ``per_coupled`` in their new
        order."""
        mca = self.m.mca
        g_old = mca.sys.a["gid"][tabs.coupled_owned]
        mca.redistribute()
        self.bind()
        a = mca.sys.a
        tabs = self._substep_tables()
        g_new = a["gid"][tabs.coupled_owned]
        return a, tabs, tuple(_follow_gids(v, g_old, g_new) for v in per_coupled)

    def _substep_tables(self):
        """SubstepTables of the present arrays (None without coupled automata), cached."""
        from hpc_mca.coupling.substeps import SubstepTables

        m = self.m
        if m.coupling is None:
            return None
        key = (m.mca.version, m.grid.version)
        if getattr(self, "_sub_key", None) != key:
            # automata between two nodes somewhere (the same answer on every rank)
            self._between_nodes = bool(np.any(m.coupling.t["xi"] > 0.0))
            self._sub_tabs = SubstepTables(m.coupling, m.grid, m.mca, self.GBC)
            self._sub_key = key
        return self._sub_tabs

    def _place_between_nodes(self, tabs):
        """Coupled automata between two nodes follow the automata on the nodes (collective:
        those may be ghosts, refreshed first)."""
        from hpc_mca.coupling.substeps import interpolate_between_nodes

        if self.world.size > 1 and self._between_nodes:
            self.m.mca.exchange("kinematics")
        a = self.m.mca.sys.a
        interpolate_between_nodes(tabs.f_ai, tabs.f_la, tabs.f_ra, tabs.f_xi, tabs.f_sx,
                                  a["x"], a["y"], a["vx"], a["vy"])

    def step(self, clk):
        """One step of every part on this rank, with the exchanges (collective)."""
        m = self.m
        dt, dt_v = S.next_dt(clk)
        t = clk[S.C_T]
        check = clk[S.C_STEP] % clk[S.C_E_EVERY] == 0.0
        self.report[S.R_BAD_PAIR] = -1.0
        ke_m = 0.0
        ie = 0.0
        md2 = 0.0
        if m.mca is not None:
            A = self.MCA[0]
            # sub-steps drive the coupled automata themselves (the automata on the interface
            # nodes keep their own velocity) and give the automata's elastic energy at t^n
            ke_c = S.drive_coupled(self.GRID, self.CPL, A) if self.substeps == 1 else 0.0
            if self.substeps == 1:
                ke_m, w_m, md2 = self._mca_stages(dt, t)
            else:
                ke_m, w_m, md2 = self._mca_substeps(dt, t, dt_v, check)
                A = self.MCA[0]
            ke_m -= ke_c
            clk[S.C_WORK] += w_m
            if check:
                ie += S.mca_elastic_energy(self.MCA, m.mca.n_owned) if self.substeps == 1 \
                    else self._pe_tn
            coupled = m.coupling is not None
            if coupled:
                if self.substeps > 1:
                    # the returned forces were set after the sub-steps: pack them now
                    S._pack(S._force_fields(self.MCA[0]), self._XF)
                m.mca.transfer("forces")
        else:
            coupled = False
        XH = self.XH
        ke_g, w_g = S.staged_nodes(self.GRID, self.GBC, self.H, self.CPL, self.ABS, self.MCA,
                                   self._XF, XH, t, dt_v, dt, coupled)
        clk[S.C_WORK] += w_g
        clk[S.C_KE_LAST] = ke_g + ke_m
        if check:
            ie += S.grid_internal_energy(self.GRID)
        m.grid.halo_run()
        dt_local = S.staged_zones(self.GRID, self.GNUM, XH, dt, self.err, self.report)
        mca_err = float(self.report[S.R_BAD_PAIR] >= 0 or
                        (m.mca is not None and m.mca.error is not None))
        red = self.world.min_array([dt_local, -self.report[S.R_ZONE_CODE],
                                    -float(self.stop_flag), -float(self.wall_checkpoint_flag),
                                    -md2 / self._md2_limit(clk), -mca_err,
                                    -float(self._may_follow(clk))])
        self.wall_checkpoint_flag = False
        rep = StepReport(dt_stable=float(red[0]), zone_failed=red[1] < 0, stop=red[2] < 0,
                         wall_checkpoint=red[3] < 0, rebuild=-red[4] > 1.0,
                         mca_failed=red[5] < 0, follow=red[6] < 0)
        self.report[S.R_DT_LOCAL] = dt_local
        self.report[S.R_MD2] = md2
        self.rebuild_pending = rep.rebuild
        self._collapsed = S.close_step(clk, dt, rep.dt_stable)
        self._checked = check
        if check:
            self.report[S.R_KE] = ke_g + ke_m
            self.report[S.R_IE] = ie
        self.last = rep
        return rep

    @staticmethod
    def _md2_limit(clk):
        return clk[S.C_MD2_LIMIT]


def _follow_gids(values, gids_old, gids_new):
    """Rows of ``values`` (by gids_old) reordered to gids_new (after a redistribution)."""
    if gids_old is None or len(gids_old) == 0 or len(gids_new) == 0:
        return np.zeros((len(gids_new), values.shape[1]))
    order = np.argsort(gids_old, kind="stable")
    pos = np.searchsorted(gids_old[order], gids_new)
    return values[order[np.minimum(pos, len(order) - 1)]]
