"""The chunked, vectorised stage kernels against the scalar formulation, bitwise.

tests/mca/reference_kernels.py holds the plain one-pair-at-a-time code of the stages. A
system stepped with it and the same system stepped with hpc_mca.mca.kernels must agree in
every bit of every field after every step, in scenes that take every branch of the kernels:
contacts closing and opening (NEAR <-> CONTACT), Coulomb and no-tension clipping, plastic
return, fracture, bonding, coupled automata, one and two materials (the kernels skip the
material lookups for one), periodic images with a moving box, chunk boundaries (pair counts
that are no multiple of the chunk) and the overlap guard. No tolerance: the rewrite must
keep every floating-point operation, its operands and its order.
"""
import math

import numpy as np
import pytest

from hpc_mca.mca import MCAError, MCASystem, Material, kernels, make_packing
from hpc_mca.mca.fields import AUTOMATON_FIELDS, PAIR_FIELDS

import reference_kernels as R  # (tests/mca is on sys.path under pytest)

SQ3 = math.sqrt(3.0)


class ReferenceSystem(MCASystem):
    """MCASystem whose stage methods run the scalar reference kernels (old convention:
    stage (a) writes rcur, stage (c) copies it to r_prev)."""

    def stage_kinematics(self, dt):
        a, p, mt, b = self.a, self.p, self.mt, self.box
        bad = R.pair_kinematics_kernel(
            p["i"], p["j"], a["gid"], p["state"], p["q_ij"], p["q_ji"], p["q0_ij"], p["q0_ji"],
            p["r_prev"], p["sig_ij"], p["sig_ji"], p["tau_ij"], p["tau_ji"], p["work"],
            p["eps_ij"], p["eps_ji"], p["gam_ij"], p["gam_ji"], p["strength"], a["x"], a["y"],
            a["vx"], a["vy"], a["omega"], a["mat"], mt.G, mt.overlap_frac, b.arr, b.px, b.py,
            dt, p["nx"], p["ny"], p["rcur"], p["dh"], p["dl"], p["de0_ij"], p["de0_ji"])
        if bad >= 0:
            raise self._overlap_error(bad)

    def stage_mean_stress(self, n_owned=None):
        a, p, mt = self.a, self.p, self.mt
        R.mean_stress_kernel(self._rows(n_owned), self.col_pair, self.col_side, p["state"],
                             p["w_ij"], p["w_ji"], p["de0_ij"], p["de0_ji"], a["mat"], mt.G,
                             mt.D, a["dsm"], a["wsum"])

    def stage_pair_update(self):
        a, p, mt = self.a, self.p, self.mt
        R.pair_update_kernel(
            p["i"], p["j"], p["state"], p["q_ij"], p["q_ji"], p["r_prev"], p["rcur"], p["dh"],
            p["dl"], p["sig_ij"], p["sig_ji"], p["tau_ij"], p["tau_ji"], p["eps_ij"],
            p["eps_ji"], p["gam_ij"], p["gam_ji"], p["work"], p["S"], a["mat"], mt.G, mt.D,
            mt.mu, a["dsm"])

    def stage_automaton_stress(self, n_owned=None):
        a, p, mt = self.a, self.p, self.mt
        R.automaton_stress_kernel(
            self._rows(n_owned), self.col_pair, self.col_side, p["state"], p["nx"], p["ny"],
            p["w_ij"], p["w_ji"], p["sig_ij"], p["sig_ji"], p["tau_ij"], p["tau_ji"], a["mat"],
            mt.G, mt.D, mt.Y0, mt.H, a["dsm"], a["sxx"], a["syy"], a["sxy"], a["szz"],
            a["smean"], a["sint"], a["smean_acc"], a["eps_p"], a["rsm"], a["rM"])

    def stage_fracture_bonding(self, dt):
        a, p, mt = self.a, self.p, self.mt
        nb, nw = R.fracture_bonding_kernel(
            p["i"], p["j"], p["state"], p["rcur"], p["q0_ij"], p["q0_ji"], p["dl"],
            p["sig_ij"], p["sig_ji"], p["tau_ij"], p["tau_ji"], p["strength"], p["work"],
            a["mat"], mt.fcrit, mt.sigma_c, mt.sigma_t, mt.sigma_crit, mt.h_break, mt.mu,
            mt.bondable, mt.sigma_bond, mt.h_bond, mt.v_bond, mt.weld_factor,
            a["sxx"], a["syy"], a["sxy"], a["szz"], dt)
        self.n_broken += nb
        self.n_bonded += nw
        return nb, nw

    def stage_forces(self, n_owned=None):
        a, p = self.a, self.p
        R.force_kernel(self._rows(n_owned), self.col_pair, self.col_side, p["state"], p["nx"],
                       p["ny"], p["S"], p["q_ij"], p["q_ji"], p["sig_ij"], p["sig_ji"],
                       p["tau_ij"], p["tau_ji"], a["fx_ext"], a["fy_ext"], a["tq_ext"],
                       a["fx"], a["fy"], a["tq"])

    def stage_integrate(self, dt, advance_coupled=False, n_owned=None):
        a = self.a
        s = slice(None) if n_owned is None else slice(0, n_owned)
        self.ke_tn = R.integrate_kernel(a["coupled"][s], a["mass"][s], a["inertia"][s],
                                        a["fx"][s], a["fy"][s], a["tq"][s], a["x"][s],
                                        a["y"][s], a["vx"][s], a["vy"][s], a["theta"][s],
                                        a["omega"][s], dt, int(advance_coupled))


def _clone(cls, s):
    """A ``cls`` system with a copy of the state of ``s`` (same storage order; the neighbour
    list is rebuilt from the positions)."""
    return cls.from_state(s.mt, {k: v.copy() for k, v in s.a.items()},
                          {k: v.copy() for k, v in s.p.items()},
                          type(s.box).from_state_dict(s.box.state_dict()), s.skin, s.contacts)


def _pair(s):
    """(new, reference) systems with the state of ``s``, built the same way."""
    return _clone(MCASystem, s), _clone(ReferenceSystem, s)


def _assert_same(new, ref, step):
    for k in AUTOMATON_FIELDS:
        assert new.a[k].tobytes() == ref.a[k].tobytes(), f"automaton field {k}, step {step}"
    for k, v in PAIR_FIELDS.items():
        if k == "rcur":            # not written by the new kernels (r^n is in r_prev)
            continue
        assert new.p[k].tobytes() == ref.p[k].tobytes(), f"pair field {k}, step {step}"
    assert new.ke_tn == ref.ke_tn or (np.isnan(new.ke_tn) and np.isnan(ref.ke_tn))
    assert (new.n_broken, new.n_bonded, new.n_rebuilds) == \
        (ref.n_broken, ref.n_bonded, ref.n_rebuilds)


def _thrown(kind, two_materials=False, elastic=False):
    """Two blocks, the upper one thrown onto the lower one: contacts, Coulomb slip, plastic
    return, Drucker-Prager fracture and bonding (``elastic``: contacts and Coulomb only);
    bottom row coupled (fixed)."""
    base = dict(Y0=4e-3, H=0.05, fracture="drucker_prager", sigma_t=3e-3, sigma_c=1.2e-2,
                mu=0.3, bondable=True, sigma_bond=6e-3, weld_factor=0.5)
    if elastic:
        base = dict(mu=0.3)
    mats = [Material.from_G_nu(1.0, 0.3, 1.0, **base)]
    if two_materials:
        other = dict(base, mu=0.6, overlap_frac=0.4)
        if not elastic:
            other.update(sigma_t=5e-3, weld_factor=0.7)
        mats.append(Material.from_G_nu(1.5, 0.25, 1.2, **other))
    nx, ny = 12, 6
    h = 0.5 * SQ3 if kind == "hex_x" else 1.0
    low = make_packing(kind, nx, ny, 1.0, (0.0, 0.0), periodic=(True, False))
    up = make_packing(kind, nx, ny, 1.0, (0.0, ny * h + 0.02), periodic=(True, False),
                      material=len(mats) - 1)
    s = MCASystem(mats, [low, up])
    rng = np.random.default_rng(3)
    a = s.a
    a["vx"][:] = 2e-3 * rng.standard_normal(s.n)
    a["vy"][:] = 2e-3 * rng.standard_normal(s.n)
    a["omega"][:] = 4e-3 * rng.standard_normal(s.n)
    a["vy"][low.n:] -= 0.03 * mats[0].cp
    bottom = np.isclose(a["y"], 0.5)
    a["coupled"][bottom] = 1
    a["vx"][bottom] = 0.0
    a["vy"][bottom] = 0.0
    return s


def _shaken(kind, fracture):
    """Doubly periodic lattice with strong random velocities: links break and weld, broken
    pairs open and close as contacts; the box is stretched (periodic images move)."""
    kw = dict(h_break=0.03) if fracture == "pair_strain" else dict(sigma_crit=1.2e-2)
    mat = Material.from_G_nu(1.0, 0.3, 1.0, Y0=2e-2, H=0.1, fracture=fracture, mu=0.3,
                             bondable=True, sigma_bond=1e-2, weld_factor=0.5, **kw)
    s = MCASystem(mat, make_packing(kind, 17, 18, 1.0, periodic=(True, True)))
    rng = np.random.default_rng(7)
    for f in ("vx", "vy", "omega"):
        s.a[f][:] = 0.04 * mat.cp * rng.standard_normal(s.n)
    s.set_box(Hdot=np.diag([1e-4, -5e-5]) * mat.cp)
    return s


CASES = {
    "thrown_hex": (lambda: _thrown("hex_x"), 200),
    "thrown_square_two_materials": (lambda: _thrown("square", True), 200),
    "thrown_hex_two_materials": (lambda: _thrown("hex_x", True), 200),
    "shaken_square_pair_strain": (lambda: _shaken("square", "pair_strain"), 150),
    "shaken_hex_stress_intensity": (lambda: _shaken("hex_x", "stress_intensity"), 150),
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_kernels_equal_scalar_formulation(name):
    make, steps = CASES[name]
    new, ref = _pair(make())
    assert new.npairs > kernels.CHUNK and new.npairs % kernels.CHUNK != 0
    dt = new.stable_dt(0.5)
    events = dict(contacts=0, plastic=0)
    for n in range(steps):
        new.step(dt)
        ref.step(dt)
        _assert_same(new, ref, n)
        events["contacts"] += int(np.sum(new.p["state"] == 0))
        events["plastic"] += int(np.sum(new.a["rM"] != 1.0))
    # the scene reached the branches it is meant to test
    assert events["contacts"] > 0 and events["plastic"] > 0
    assert new.n_broken > 0 and new.n_bonded > 0


def test_driver_run_equals_scalar_formulation():
    """MCASystem.run (numba driver, fused force + leapfrog) against the reference step."""
    new, ref = _pair(_thrown("hex_x", True))
    dt = new.stable_dt(0.5)
    new.run(150, dt)
    for _ in range(150):
        ref.step(dt)
    _assert_same(new, ref, 150)


@pytest.mark.parametrize("kind,two", [("hex_x", True), ("square", False)])
def test_elastic_driver_equals_scalar_formulation(kind, two):
    """Elastic materials, no fracture, no bonding (the steps in which the engine calls the
    fused group stage_pair_stress_forces): MCASystem.run step by step against the
    reference, through contacts closing and opening."""
    new, ref = _pair(_thrown(kind, two, elastic=True))
    assert not kernels.can_yield(new.mt.Y0)
    assert not kernels.links_can_change(new.mt.fcrit, new.mt.bondable)
    dt = new.stable_dt(0.5)
    contacts = 0
    for n in range(200):
        new.run(1, dt)
        ref.step(dt)
        _assert_same(new, ref, n)
        contacts += int(np.sum(new.p["state"] == 0))
    assert contacts > 0 and new.n_rebuilds > 1


def test_overlap_guard_reports_the_same_pair():
    """Two blocks driven into each other: both formulations stop at the same step with the
    same message (the overlapping pair with the smallest gids)."""
    mat = Material.from_G_nu(1.0, 0.3, 1.0, mu=0.3)
    pk = [make_packing("square", 20, 15, 1.0, (0.0, 0.0), periodic=(True, False)),
          make_packing("square", 20, 15, 1.0, (0.0, 15.0), periodic=(True, False))]
    s = MCASystem(mat, pk)
    s.a["vy"][: pk[0].n] = 0.5 * mat.cp
    s.a["vy"][pk[0].n:] = -0.5 * mat.cp
    new, ref = _pair(s)
    dt = new.stable_dt(0.5)
    msgs = []
    for s in (new, ref):
        with pytest.raises(MCAError) as err:
            for _ in range(2000):
                s.step(dt)
        msgs.append(str(err.value))
    assert msgs[0] == msgs[1]
    assert new.nstep == ref.nstep > 0


def test_owned_subset_equals_scalar_formulation():
    """Per-automaton stages over the first n_owned automata only (the MPI layer's owned
    automata), n_owned no multiple of the stress chunk."""
    s = _thrown("hex_x")
    dt = s.stable_dt(0.5)
    s.run(120, dt)
    new, ref = _pair(s)
    n_owned = new.n // 2 + 3
    assert n_owned % kernels.STRESS_CHUNK != 0
    for s in (new, ref):
        s.stage_kinematics(dt)
        s.stage_mean_stress(n_owned)
        s.stage_pair_update()
        s.stage_automaton_stress(n_owned)
        s.stage_forces(n_owned)
        s.stage_integrate(dt, n_owned=n_owned)
    assert np.any(new.a["rM"][:n_owned] != 1.0)
    _assert_same(new, ref, 0)


def _tuples(s):
    K = kernels
    return (tuple(s.a[k] for k in K.DRIVER_A), tuple(s.p[k] for k in K.DRIVER_P),
            (s.row_ptr, s.col_pair, s.col_side), tuple(getattr(s.mt, k) for k in K.DRIVER_M),
            (s.box.arr, s.box.px, s.box.py))


@pytest.mark.parametrize("owned_fraction", [1.0, 0.6])
def test_group_pair_stress_forces_equals_two_groups(owned_fraction):
    """stage_pair_stress_forces (one call for elastic steps without link changes) against
    stage_pair_stress + stage_fracture_forces, the engine's sequence, over all automata and
    over an owned subset (the others then play the ghosts)."""
    s = _thrown("hex_x", True, elastic=True)
    dt = s.stable_dt(0.5)
    s.run(60, dt)                       # the blocks have met
    one, two = _clone(MCASystem, s), _clone(MCASystem, s)
    n_owned = int(owned_fraction * s.n)
    contacts = 0
    for _ in range(40):
        for sysm, fused in ((one, True), (two, False)):
            A, P, C, M, B = _tuples(sysm)
            assert kernels.stage_kinematics_mean(A, P, C, M, B, dt, n_owned) < 0
            if fused:
                kernels.stage_pair_stress_forces(A, P, C, M, n_owned)
            else:
                kernels.stage_pair_stress(A, P, C, M, n_owned)
                events = np.zeros(2, np.int64)
                kernels.stage_fracture_forces(A, P, C, M, dt, n_owned, False, events)
            sysm.ke_tn = kernels.stage_integrate(A, dt, 0, n_owned)
        contacts += int(np.sum(one.p["state"] == 0))
        _assert_same(one, two, 0)
    assert contacts > 0
