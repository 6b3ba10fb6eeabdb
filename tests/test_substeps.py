"""Where the previous sub-cycling scheme's extra interface reflection came from.

``[mca] substeps = N`` (d = h/N, the grid stepping at N x the automata's step) used to drive
the coupled automata through the grid step with the interface nodes' old velocity
V^{n-1/2} and return the mean of the N sub-step forces: 3.3 x the common step's reflection
of a plane P wave (1.43 % against 0.44 %, N = 2), an energy error that grew with every
crossing, and growth from white noise at the default Courant factor 0.5. The three causes
named in issue 12, each removed in turn from that scheme (test-local copies of it, below):

1. the drive of the coupled automata inside the grid step: moving them with the end-of-step
   velocity the nodes are heading for, V^{n-1/2} + dt (F_grid + F_mca(previous step))/M,
   changes nothing (1.46 %): the drive is not the cause;
2. the averaging of the returned force: its mean stands for t^n + (N - 1)/(2N) dt, not for
   the t^n of the grid's kick, a delay of the automata's force on the grid by a quarter
   grid step at N = 2. Handing every sub-step's impulse to the grid kick whose half-step
   window it falls in (the later half carried to the next kick, none lost) cuts the
   reflection to 0.54 % (1.23 x the common step): this is most of it;
3. the interface-node mass seen by the sub-steps: the automata saw a node that did not move
   in response to them within the grid step. The shipped scheme (the interface nodes take
   the sub-steps, hpc_mca/coupling/substeps.py) removes this and the timing at once:
   0.448 % (1.02 x).
"""
import os
import sys

import numpy as np
import pytest

from helpers import ROOT, read_sensors, run_inprocess

sys.path.insert(0, os.path.join(ROOT, "tools"))
from interface_jobs import plane_wave_job, pulse  # noqa: E402
from test_coupling import reflection  # noqa: E402

H = 1e-3


def previous_scheme(drive="old velocity", force="mean"):
    """A Stepper._mca_substeps with the previous scheme, one cause optionally removed.

    drive : "old velocity" (coupled automata move with V^{n-1/2}) or "predicted" (with the
    velocity the nodes are heading for); force : "mean" (the sub-step mean) or "on time"
    (each impulse to the grid kick whose window holds it; carried on the stepper, one rank,
    no restart: a test-only device)."""
    from hpc_mca.coupling import substeps as SS
    from hpc_mca.coupling.substeps import interpolate_between_nodes
    from hpc_mca.engine import stages as S

    def _mca_substeps(self, dt, t, dt_v, check):
        m = self.m
        mca = m.mca
        n = self.substeps
        dts = dt / n
        a = mca.sys.a
        ke_c = S.drive_coupled(self.GRID, self.CPL, self.MCA[0])      # R^n, V^{n-1/2}
        if drive == "predicted":
            tabs = self._substep_tables()
            mass, v = SS.node_state(m.grid, tabs)
            f, _ = SS.grid_forces(m.grid, tabs, self.H, t)
            for q in range(tabs.n_nodes):       # + the coupling force of the last step
                part = m.grid.parts[tabs.q_part[q]]
                li, r = tabs.q_li[q], tabs.q_row[q]
                f[q] += part.fcpl[:, li, r] + part.fcpl_ext[:, li, r]
            v_end = v + dt_v * f / mass[:, None]
            a["vx"][tabs.q_auto] = v_end[:, 0]
            a["vy"][tabs.q_auto] = v_end[:, 1]
            interpolate_between_nodes(tabs.f_ai, tabs.f_la, tabs.f_ra, tabs.f_xi, tabs.f_sx,
                                      a["x"], a["y"], a["vx"], a["vy"])
            c = tabs.coupled_owned
            ke_c = SS.coupled_kinetic_energy(c, a["mass"], a["vx"], a["vy"])
        work = 0.0
        forces = []
        for s in range(n):
            ke, w, md2 = self._mca_stages(dts, t + s * dts)
            work += w
            if s == 0:
                ke0 = ke - ke_c
                if check:
                    self._pe_tn = S.mca_elastic_energy(self.MCA, mca.n_owned)
            forces.append(np.stack([a["fx"], a["fy"]]))
        if force == "mean":
            out = sum(forces) / n
        else:
            # impulse k acts over [t^n + (k - 1/2) dts, t^n + (k + 1/2) dts]; the share
            # inside the kick window [t^n - dt/2, t^n + dt/2] now, the rest next step
            now = np.clip(n / 2 - np.arange(n) + 0.5, 0.0, 1.0)
            out = sum(now[k] * forces[k] for k in range(n)) / n
            out = out + getattr(self, "_carry", 0.0)
            self._carry = sum((1.0 - now[k]) * forces[k] for k in range(n)) / n
        a["fx"][:] = out[0]
        a["fy"][:] = out[1]
        return ke0, work, md2

    return _mca_substeps


def _reflection(tmp_path, name, substeps, monkeypatch=None, scheme=None, **kw):
    from hpc_mca.engine.stepper import Stepper

    if scheme is not None:
        monkeypatch.setattr(Stepper, "_mca_substeps", scheme)
    text = plane_wave_job(wave="P", n_sub=2, kinds=("grid", "mca"), courant=0.5,
                          substeps=substeps, **kw)
    sim = run_inprocess(text, tmp_path, out=name)
    if scheme is not None:
        monkeypatch.undo()
    return reflection(read_sensors(sim.out_dir), "P", "vy", 20), sim


@pytest.mark.slow
def test_causes_of_the_extra_reflection_removed_in_turn(tmp_path, monkeypatch):
    # N = 2, P pulse at 20 zones per pulse width, Courant 0.5. Bars around the measured
    # ratios to the common step (3.3, 3.3, 1.23, 1.02): the previous scheme > 2.5, its
    # predicted drive within 10 % of it, the on-time impulses < 1.35, shipped < 1.1.
    common, _ = _reflection(tmp_path, "common", 1)
    prev, _ = _reflection(tmp_path, "prev", 2, monkeypatch, previous_scheme())
    drive, _ = _reflection(tmp_path, "drive", 2, monkeypatch,
                           previous_scheme(drive="predicted"))
    timed, _ = _reflection(tmp_path, "timed", 2, monkeypatch,
                           previous_scheme(force="on time"))
    shipped, _ = _reflection(tmp_path, "shipped", 2)
    got = {k: v / common for k, v in (("previous", prev), ("predicted drive", drive),
                                      ("impulses on time", timed), ("shipped", shipped))}
    assert got["previous"] > 2.5, got
    assert abs(drive / prev - 1.0) < 0.1, got
    assert got["impulses on time"] < 1.35, got
    assert got["shipped"] < 1.1, got


@pytest.mark.slow
def test_previous_scheme_energy_did_not_come_back(monkeypatch):
    # the round trip of tests/test_coupling.py (grid -> automata -> grid) with the previous
    # scheme: the energy balance after it is off by 3e-3 (the shipped scheme: 2e-7), so the
    # error is made at the crossings, not the leapfrog energies' step dependence
    from hpc_mca.engine.stepper import Stepper
    from test_coupling import _energy_balance, _with_end

    c = pulse("P", 20, H)[0]
    text = plane_wave_job(wave="P", n_sub=2, kinds=("grid", "mca"), length=100, courant=0.5,
                          substeps=2)
    monkeypatch.setattr(Stepper, "_mca_substeps", previous_scheme())
    tau, err = _energy_balance(_with_end(text, 4.5 * 100 * H / c), 100)
    back = (tau > 3.7) & (tau < 4.4)
    assert np.abs(err[back]).min() > 1e-3, err[back]


# --- the shipped friction job with small sub-stepped automata ------------------------------
SMALL_FRICTION = os.path.join(ROOT, "jobs", "friction_small.toml")
DEFAULT_JOB = os.path.join(ROOT, "hpc_mca", "jobs", "default.toml")


def test_small_friction_job_is_accepted():
    # jobs/friction_small.toml: the default contact spot with automata d = h/2 sub-stepped
    # twice; `check` accepts it and reports what the job means: 80 x 13 automata (d = 1.25
    # nm over 100 x 15 nm), 2 x 80 of them coupled to the two grid bodies, 2 sub-steps
    from helpers import run_cli

    res = run_cli(["check", SMALL_FRICTION, "--no-calibrate"])
    assert res.returncode == 0, res.stderr
    assert "automata: 1040 in 1 mca block(s), 160 coupled to the grid" in res.stdout
    assert "2 automata sub-steps per step" in res.stdout
    assert "output dir 'output/friction_small'" in res.stdout


@pytest.mark.mpi
def test_small_friction_job_short_run(tmp_path):
    # 1500 grid steps (0.24 ns: the load ramp of 0.2 ns and a little after) on 1 and 2
    # ranks, against the default job (d = h, common step, same grid step) on 2 ranks:
    # * decomposition independent: every state array and record bitwise equal on 1 and 2
    #   ranks (the sub-steps' exchanges between ranks change nothing);
    # * the link balance closes exactly: linked at the end = linked at the start - broken +
    #   welded (as tests/test_friction.py checks it for the default job);
    # * the layer carries the load: mean normal force over (0.2, 0.24] ns within 10 % of
    #   P W = 0.5 GPa x 100 nm = 50 N/m (quasi-static: the upper body's P transit, 4 ps, is
    #   1/50 of the ramp; measured 50.2 N/m, the default job 50.7 N/m); mu finite;
    # * no energy made: (E_kin + E_int) / W_ext <= 1 and within 0.05 of the default job's
    #   (both lose ~10 % to the broken links and the Coulomb contacts; measured 0.911 and
    #   0.900).
    import json

    from helpers import run_cli

    from hpc_mca.config import load_job
    from hpc_mca.scenes.build import mca_global_system

    def run(path, ranks, name):
        dump = tmp_path / f"{name}.npz"
        res = run_cli(["run", path, "--out", str(tmp_path / name), "--steps", "1500",
                       "--dump-state", str(dump)], ranks=ranks, cwd=tmp_path, timeout=900)
        assert res.returncode == 0, res.stderr[-2000:]
        with open(tmp_path / name / "summary.json") as f:
            return np.load(dump), read_sensors(tmp_path / name), json.load(f)

    s1, r1, _ = run(SMALL_FRICTION, 1, "small1")
    s2, r2, sum2 = run(SMALL_FRICTION, 2, "small2")
    _, rd, sumd = run(DEFAULT_JOB, 2, "default")
    for k in s1.files:
        assert np.array_equal(s1[k], s2[k]), k
    for v in ("friction_force", "normal_force", "links_broken", "links_welded", "vx"):
        assert np.array_equal(r1[v].values, r2[v].values, equal_nan=True), v
    system, _ = mca_global_system(load_job(SMALL_FRICTION))
    linked0 = int(np.sum(system.p["state"] == 1))
    assert sum2["links_broken"] > 100
    assert int(np.sum(s2["mca_p_state"] == 1)) == \
        linked0 - sum2["links_broken"] + sum2["links_welded"]
    ratio = {}
    for name, ds, s in (("small", r2, sum2), ("default", rd, sumd)):
        late = (ds.time.values > 0.2e-9) & (ds.time.values <= 0.24e-9)
        fn = ds.normal_force.values[late].mean()
        mu = ds.friction_coefficient.values[late]
        ratio[name] = (s["kinetic_energy"] + s["internal_energy"]) / s["external_work"]
        print(f"{name}: normal force {fn:.2f} N/m, mu {np.mean(mu):.3f}, E/W {ratio[name]:.4f}, "
              f"{s['steps_per_s']:.1f} steps/s, links broken {s['links_broken']}")
        assert abs(fn / 50.0 - 1.0) < 0.10, (name, fn)
        assert np.all(np.isfinite(mu)), name
    assert ratio["small"] <= 1.0 and abs(ratio["small"] - ratio["default"]) < 0.05, ratio


def test_substepped_automaton_velocity_is_its_last_substep(tmp_path):
    # docs/theory.md#sub-cycling: a sensor on a sub-stepped automaton records the half-step
    # velocity of its own last sub-step, t^{n+1} - dt/(2N), (N - 1) dt/(2N) later than the
    # sample's velocity_time (t^{n+1} - dt/2). P pulse grid -> automata (d = h/2, N = 2),
    # sensor 20 zones into the automata. The same job at the common step dt/2 steps the
    # automata as the sub-steps do; its record, interpolated to the sub-stepped run's
    # velocity_time + dt/4, must match far better than at velocity_time itself (an offset
    # of dt/4 is ~4 % of the peak at 20 zones per pulse width). What is left is the grid's
    # dispersion at the two Courant numbers (a phase shift of ~3e-4 of the travel time per
    # zone, ~0.1 dt/4 over the 40 grid zones here; 0.3 dt/4 over 100 zones gave 1.7 %) and
    # the joint's sub-stepped vs common-step difference. Measured: 3.07 % at velocity_time,
    # 0.72 % at + dt/4, the best of 41 shifts in [-dt/2, dt/2] at +0.325 dt (what is left
    # of the grid's and the joint's phase). Bars: < 0.3 x the misfit at velocity_time, best
    # shift within (0.15, 0.4) dt (a velocity at velocity_time would put it at 0).
    from scipy.interpolate import CubicSpline

    kw = dict(wave="P", n_sub=2, kinds=("grid", "mca"), length=40, courant=0.5)
    common = read_sensors(run_inprocess(plane_wave_job(**kw), tmp_path, out="c").out_dir)
    sub = read_sensors(run_inprocess(plane_wave_job(substeps=2, **kw), tmp_path,
                                     out="s").out_dir)
    k = 3                                                    # "far": 1.5 L, in the automata
    ref = CubicSpline(common.velocity_time.values, common["vy"].values[:, k])
    t_v = sub.velocity_time.values
    dt = np.diff(sub.time.values)
    assert np.allclose(dt[1:-1], dt[1], rtol=1e-9)
    v = sub["vy"].values[:, k]
    inside = (t_v > common.velocity_time.values[2]) & (t_v < common.velocity_time.values[-2])
    peak = np.abs(v).max()
    at_stamp = np.abs(v - ref(t_v))[inside].max() / peak
    at_last_substep = np.abs(v - ref(t_v + dt[1] / 4))[inside].max() / peak
    shifts = np.linspace(-0.5, 0.5, 41)
    best = shifts[np.argmin([np.abs(v - ref(t_v + f * dt[1]))[inside].max() for f in shifts])]
    print(f"sub-stepped automaton vs common step: at velocity_time {at_stamp:.3%}, "
          f"at velocity_time + dt/4 {at_last_substep:.3%}; best shift {best:+.3f} dt")
    assert at_last_substep < 0.3 * at_stamp, (at_stamp, at_last_substep)
    assert 0.15 < best < 0.4, best
