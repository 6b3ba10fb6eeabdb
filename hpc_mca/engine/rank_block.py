"""K whole steps on one of P ranks in one compiled call: the stages and the exchanges between.

:func:`run_block_ranks` is the several-rank form of :func:`hpc_mca.engine.stages.run_block`
(without sub-steps). It calls the compiled stages of :mod:`hpc_mca.engine.stages` in the order
:meth:`hpc_mca.engine.stepper.Stepper.step` calls them, and between them the compiled
exchanges of :mod:`hpc_mca.parallel.jitcomm` over the same buffers the staged path's
persistent messages use; so a step is bitwise the staged path's step:

======  ===============================================  ===================================
stage   compiled call (engine.stages)                    exchange after it (plan)
======  ===============================================  ===================================
S0      drive_coupled; pack_kinematics                   kinematics of ghost automata (PK)
S1      staged_damping (pair damping only)               their damped velocities (PV)
S2      staged_kinematics                                dsm, wsum (PD)
S3      staged_pair_stress                               stresses (PS)
S4      staged_finish                                    forces of coupled ghosts (PF)
S5      staged_nodes                                     ghost node columns (PH)
S6      staged_zones                                     min-reduction of the step's report
======  ===============================================  ===================================

The block returns to Python for everything that is not fixed-size (see ST_* of
engine.stages; the stepper does the rest): a neighbour rebuild, a column hand-over (checked
every ``follow_every`` steps in the step's reduction: it returns only where some rank's
columns may move), energy checks, a full sample buffer, failures, a stop. A stop or
wall-checkpoint request of this rank (``flags``) enters the reductions of this block.
This module calls no MPI itself (jitcomm does, through the MPI functions at the addresses in
COMM) and does no I/O; its functions are cached on disk like the stages.
"""
import numpy as np

from hpc_mca.engine import stages as S
from hpc_mca.jit import njit
from hpc_mca.parallel import jitcomm as J

# flags (float64) handed in: this rank's stop request, wall-checkpoint request, MCA error
F_STOP, F_WALL, F_MCA_ERR = 0, 1, 2
# the reduction of a step (float64, all negated but dt: the minimum is the "any" of a flag)
RED_DT, RED_ZONE, RED_STOP, RED_WALL, RED_REBUILD, RED_MCA, RED_FOLLOW = range(7)
RED_N = 7
# where each exchange's time is counted (jitcomm.SLOTS)
SL_K, SL_V, SL_D, SL_S, SL_F, SL_H, SL_R = range(J.N_SLOTS)


@njit(cache=True, inline="always")     # into run_block_ranks: see engine.stages, staged_*
def _mca_step(MCA, MX, MBC, ABS, BAND, H, GRID, CPL, XK, XV, XD, XS, XF, PK, PV, PD, PS,
              dt, t, report, traffic, seconds, COMM):
    """S0-S4 with their exchanges (Stepper._mca_stages and the driving of the coupled
    automata): (ke less the coupled automata's share, work, md2)."""
    ke_c = S.drive_coupled(GRID, CPL, MCA[0])
    S.pack_kinematics(MCA, XK)
    J.exchange(PK, traffic, seconds[SL_K:], COMM)
    if MX[4]:
        S.staged_damping(MCA, MX, XK, XV, dt)
        J.exchange(PV, traffic, seconds[SL_V:], COMM)
        bad = S.staged_kinematics(MCA, MX, MBC, H, XV, XD, dt, t, MX[4])
    else:
        bad = S.staged_kinematics(MCA, MX, MBC, H, XK, XD, dt, t, MX[4])
    if bad >= 0 and report[S.R_BAD_PAIR] < 0:
        report[S.R_BAD_PAIR] = bad
    J.exchange(PD, traffic, seconds[SL_D:], COMM)
    S.staged_pair_stress(MCA, MX, XD, XS)
    J.exchange(PS, traffic, seconds[SL_S:], COMM)
    ke, work, md2 = S.staged_finish(MCA, MX, MBC, ABS, BAND, H, XS, XF, dt, t)
    return ke - ke_c, work, md2


@njit(cache=True)
def _sample(clk, report, GRID, SENS, MCA, MX, FR, samples, s_t, s_step, s_dt, s_ev, t_key,
            t_fx, t_fy, t_ptr):
    """The sensor sample of this step and this rank's friction pair terms (summed in one
    global key order by the friction monitor later). Returns True when the buffers cannot
    take another sample."""
    k = int(report[S.R_NSAMPLES])
    S.sample_sensors(GRID, SENS, MCA[0], samples[k])
    s_t[k] = clk[S.C_T]
    s_step[k] = clk[S.C_STEP]
    s_dt[k] = clk[S.C_DT_PREV]
    o = t_ptr[k]
    if FR[1] > 0:
        keys, fx, fy = S.friction_terms(FR, MCA, MX[1])
        m = keys.shape[0]
        t_key[o:o + m] = keys
        t_fx[o:o + m] = fx
        t_fy[o:o + m] = fy
        o += m
        s_ev[k, 0] = MX[5][0]
        s_ev[k, 1] = MX[5][1]
    t_ptr[k + 1] = o
    report[S.R_NSAMPLES] = k + 1
    # the next sample may hold every pair of this rank
    return k + 1 >= samples.shape[0] or \
        (FR[1] > 0 and t_key.shape[0] - o < MCA[1][0].shape[0])


@njit(cache=True)
def run_block_ranks(K, clk, report, err, flags, red, GRID, GNUM, GBC, H, CPL, ABS, has_mca,
                    coupled, MCA, MX, MBC, BAND, SENS, FR, XK, XV, XD, XS, XF, XH, PK, PV,
                    PD, PS, PF, PH, traffic, seconds, op_min, op_sum, COMM, follow_every, FOL,
                    sampling, samples, s_t, s_step, s_dt, s_ev, t_key, t_fx, t_fy, t_ptr, erec):
    """Up to K whole steps of this rank (collective: every rank takes the same steps and
    returns with the same status, report[R_STATUS]). Arguments as engine.stages.run_block,
    and: flags (3,) this rank's stop / wall-checkpoint requests and MCA error (F_*); red (6,)
    the last step's reduction (RED_*); X*: the compiled stages' exchange descriptors; P*:
    the jitcomm plans of the same exchanges; traffic, seconds: jitcomm's counters; COMM:
    jitcomm.calls(); op_min, op_sum: jitcomm.OP_MIN, jitcomm.OP_SUM (the energies of a check
    step are summed over the ranks in the block, as World.sum_array sums them, and tested
    there: engine.stages.record_energy); follow_every: steps between two column hand-over
    checks (0: none), FOL:
    this rank's strip (engine.stages.FOL_*; the block returns for the hand-over only where
    some rank's columns may move, engine.stages.columns_may_move); sampling:
    whether samples are recorded; s_ev (cap, 2) links broken and welded at each sample;
    t_key, t_fx, t_fy: the friction pair terms of the samples, those of sample k at
    [t_ptr[k], t_ptr[k + 1]). Returns the number of steps taken."""
    report[S.R_STATUS] = S.ST_DONE
    report[S.R_NSAMPLES] = 0.0
    report[S.R_NENERGY] = 0.0
    t_ptr[0] = 0
    vals = np.empty(RED_N)
    e_loc = np.empty(3)
    e_sum = np.empty(3)
    done = 0
    while done < K:
        if S.finished(clk):
            break
        dt, dt_v = S.next_dt(clk)
        t = clk[S.C_T]
        check = clk[S.C_STEP] % clk[S.C_E_EVERY] == 0.0
        report[S.R_BAD_PAIR] = -1.0
        ke_m = 0.0
        ie = 0.0
        md2 = 0.0
        if has_mca:
            ke_m, w_m, md2 = _mca_step(MCA, MX, MBC, ABS, BAND, H, GRID, CPL, XK, XV, XD,
                                       XS, XF, PK, PV, PD, PS, dt, t, report, traffic,
                                       seconds, COMM)
            clk[S.C_WORK] += w_m
            if check:
                ie += S.mca_elastic_energy(MCA, MX[1])
            if coupled:
                J.exchange(PF, traffic, seconds[SL_F:], COMM)
        ke_g, w_g = S.staged_nodes(GRID, GBC, H, CPL, ABS, MCA, XF, XH, t, dt_v, dt,
                                   coupled)
        clk[S.C_WORK] += w_g
        clk[S.C_KE_LAST] = ke_g + ke_m
        if check:
            ie += S.grid_internal_energy(GRID)
        J.exchange(PH, traffic, seconds[SL_H:], COMM)
        dt_local = S.staged_zones(GRID, GNUM, XH, dt, err, report)
        mca_err = 1.0 if (report[S.R_BAD_PAIR] >= 0 or flags[F_MCA_ERR] != 0.0) else 0.0
        vals[RED_DT] = dt_local
        vals[RED_ZONE] = -report[S.R_ZONE_CODE]
        vals[RED_STOP] = -flags[F_STOP]
        vals[RED_WALL] = -flags[F_WALL]
        vals[RED_REBUILD] = -md2 / clk[S.C_MD2_LIMIT]
        vals[RED_MCA] = -mca_err
        vals[RED_FOLLOW] = -1.0 if follow_every > 0 and \
            (int(clk[S.C_STEP]) + 1) % follow_every == 0 and \
            S.columns_may_move(GRID, FOL) else 0.0
        J.min_reduce(vals, red, op_min, traffic, seconds[SL_R:], COMM)
        flags[F_WALL] = 0.0
        done += 1
        report[S.R_DT_LOCAL] = dt_local
        report[S.R_MD2] = md2
        collapsed = S.close_step(clk, dt, red[RED_DT])
        if check:
            report[S.R_KE] = ke_g + ke_m
            report[S.R_IE] = ie
        # the order of Stepper._after_step
        if red[RED_ZONE] < 0:
            report[S.R_STATUS] = S.ST_ZONE
            break
        if red[RED_MCA] < 0:
            report[S.R_STATUS] = S.ST_OVERLAP
            break
        if collapsed:
            report[S.R_STATUS] = S.ST_COLLAPSE
            break
        full = False
        if sampling and clk[S.C_STEP] % clk[S.C_S_EVERY] == 0.0:
            full = _sample(clk, report, GRID, SENS, MCA, MX, FR, samples, s_t, s_step,
                           s_dt, s_ev, t_key, t_fx, t_fy, t_ptr)
        if red[RED_STOP] < 0:
            report[S.R_STATUS] = S.ST_STOP
            break
        if check:
            e_loc[0] = ke_g + ke_m
            e_loc[1] = ie
            e_loc[2] = clk[S.C_WORK]
            J.allreduce(e_loc, e_sum, op_sum, traffic, seconds[SL_R:], COMM)
            if S.record_energy(clk, erec, report, e_sum[0], e_sum[1], e_sum[2]):
                report[S.R_STATUS] = S.ST_ENERGY_FAILED if report[S.R_E_FAIL] != S.E_OK \
                    else S.ST_SAMPLES
                break
        if full:
            report[S.R_STATUS] = S.ST_SAMPLES
            break
        if clk[S.C_T] >= clk[S.C_STOP_TIME] * (1.0 - 1e-12) or \
                clk[S.C_STEP] >= clk[S.C_STOP_STEP] or red[RED_WALL] < 0:
            report[S.R_STATUS] = S.ST_STOP
            break
        if red[RED_FOLLOW] < 0:
            break                              # the column hand-over (Python), ST_DONE
        if -red[RED_REBUILD] > 1.0:
            report[S.R_STATUS] = S.ST_REBUILD
            break
    return done
