"""The coupled step of one rank: the compiled stages and the exchanges between them.

:class:`Stepper` holds the kernel arguments of the model's parts (rebuilt only when a part's
arrays change) and advances the run:

* on one rank without sub-steps, :meth:`Stepper.block` runs up to K whole steps in one
  compiled call (:func:`hpc_mca.engine.stages.run_block`);
* otherwise :meth:`Stepper.block` runs :meth:`Stepper.step` K times: the same compiled
  stages with the ghost exchanges between them and one reduction per step (the next stable
  step and every rank's flags, :class:`StepReport`).

Both paths call the same compiled stages in the same order, so a run is bitwise the same on
any number of ranks. The loop around it (schedules, output, checkpoints) is
:mod:`hpc_mca.engine.runner`.
"""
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
        self._collapsed = False
        self._checked = False
        self.bind()

    # -- kernel arguments ------------------------------------------------------------------------
    def bind(self):
        """(Re)build the kernel arguments whose parts' arrays changed."""
        m = self.m
        keys = (m.grid.version, m.mca.version if m.mca is not None else None,
                m.mca.pairs_version if m.mca is not None else None)
        if keys == self._keys:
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
        self.FR = m.friction.side if m.friction is not None else np.zeros(0, np.int8)

    # -- one rank: K steps compiled ----------------------------------------------------------------
    def block(self, K, clk, samples):
        """Up to K steps (collective). samples: the SampleBuffer of the block (fused path)
        or None. Returns the number of steps taken; self.report holds why it returned."""
        if self.rebuild_pending:
            self.m.mca.refresh_neighbours()
            self.rebuild_pending = False
        self.bind()
        if not self.fused:
            return self._staged_block(K, clk, samples)
        b = samples
        done = S.run_block(K, clk, self.report, self.err, self.GRID, self.GNUM, self.GBC,
                           self.H, self.CPL, self.ABS, self.m.mca is not None, self.MCA,
                           self.MX, self.MBC, self.BAND, self.SENS, self.FR, b.values, b.t,
                           b.step, b.dt, b.fric)
        b.n = int(self.report[S.R_NSAMPLES])
        if self.report[S.R_STATUS] == S.ST_REBUILD:
            self.rebuild_pending = True
        return done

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
        if m.grid_follow and self.world.size > 1 and \
                int(clk[S.C_STEP]) % m.follow_interval == 0:
            if m.grid.follow_positions() and m.mca is not None and m.coupling is not None:
                # coupled automata follow their columns to the new owners now, before the
                # next step drives them (every rank sees the same moved flag)
                m.mca.redistribute()
                self.rebuild_pending = False
            self.bind()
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

    def _mca_substeps(self, dt, t):
        """``substeps`` MCA steps of dt/n_sub (collective). Coupled automata start at the
        interface nodes' R^n, V^{n-1/2} and move kinematically, R += dt_sub V; their force
        returned to the grid is the time average over the sub-steps (PHYSICS.md 3.2).
        Returns (kinetic energy at t^n of the first sub-step, work, md2 of the last)."""
        mca = self.m.mca
        n_sub = self.substeps
        dts = dt / n_sub
        fx = fy = None
        ke0 = 0.0
        work = 0.0
        a = mca.sys.a
        md2 = 0.0
        for s in range(n_sub):
            ke, w, md2 = self._mca_stages(dts, t + s * dts)
            work += w
            if s == 0:
                ke0 = ke
            a_now = mca.sys.a
            if fx is None:
                fx, fy = a_now["fx"].copy(), a_now["fy"].copy()
            elif a_now is not a:             # redistributed: restart the average there
                fx, fy = a_now["fx"] * (s + 1), a_now["fy"] * (s + 1)
            else:
                fx += a_now["fx"]
                fy += a_now["fy"]
            a = a_now
            if s < n_sub - 1:
                d2 = md2 / mca.rebuild_threshold2()
                if -self.world.min_array([-d2])[0] > 1.0:
                    mca.redistribute()
                    self.bind()
        a["fx"][:] = fx / n_sub
        a["fy"][:] = fy / n_sub
        return ke0, work, md2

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
            ke_c = S.drive_coupled(self.GRID, self.CPL, A)
            if self.substeps == 1:
                ke_m, w_m, md2 = self._mca_stages(dt, t)
            else:
                ke_m, w_m, md2 = self._mca_substeps(dt, t)
                A = self.MCA[0]
            ke_m -= ke_c
            clk[S.C_WORK] += w_m
            if check:
                ie += S.mca_elastic_energy(self.MCA, m.mca.n_owned)
            coupled = m.coupling is not None
            if coupled:
                if self.substeps > 1:
                    # the averaged forces were set after the sub-steps: pack them now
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
                                    -md2 / self._md2_limit(clk), -mca_err])
        self.wall_checkpoint_flag = False
        rep = StepReport(dt_stable=float(red[0]), zone_failed=red[1] < 0, stop=red[2] < 0,
                         wall_checkpoint=red[3] < 0, rebuild=-red[4] > 1.0,
                         mca_failed=red[5] < 0)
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
