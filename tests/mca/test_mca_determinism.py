"""Storage-order independence (bitwise), step() == run(), and checkpoint round trip.

Scene: two hex_x blocks, periodic in x, the upper one thrown onto the lower one, with
plasticity, Drucker-Prager fracture, Coulomb contacts and bonding all active, the bottom row
coupled (fixed) and random initial velocities and spins; 200 steps.
"""
import numpy as np

from hpc_mca.mca import Box, MCASystem, Material, make_packing, sorted_state
from hpc_mca.mca.fields import AUTOMATON_FIELDS, PAIR_FIELDS

SQ3 = np.sqrt(3.0)


def _scene():
    mat = Material.from_G_nu(1.0, 0.3, 1.0, Y0=4e-3, H=0.05, fracture="drucker_prager",
                             sigma_t=3e-3, sigma_c=1.2e-2, mu=0.3, bondable=True,
                             sigma_bond=6e-3, weld_factor=0.5)
    nx, ny = 12, 6
    h = 0.5 * SQ3
    low = make_packing("hex_x", nx, ny, 1.0, (0.0, 0.0), periodic=(True, False))
    up = make_packing("hex_x", nx, ny, 1.0, (0.0, ny * h + 0.02), periodic=(True, False))
    s = MCASystem(mat, [low, up])
    rng = np.random.default_rng(3)
    a = s.a
    a["vx"][:] = 2e-3 * rng.standard_normal(s.n)
    a["vy"][:] = 2e-3 * rng.standard_normal(s.n)
    a["omega"][:] = 4e-3 * rng.standard_normal(s.n)
    a["vy"][low.n:] -= 0.03 * mat.cp
    bottom = np.isclose(a["y"], 0.5)
    a["coupled"][bottom] = 1
    a["vx"][bottom] = 0.0
    a["vy"][bottom] = 0.0
    return mat, s


def _clone(s, perm_a=None, perm_p=None):
    a = {k: v.copy() for k, v in s.a.items()}
    p = {k: v.copy() for k, v in s.p.items()}
    if perm_a is not None:
        a = {k: v[perm_a] for k, v in a.items()}
    if perm_p is not None:
        p = {k: v[perm_p] for k, v in p.items()}
    return MCASystem.from_state(s.mt, a, p, Box.from_state_dict(s.box.state_dict()), s.skin,
                                s.contacts)


def _assert_bitwise_equal(s1, s2, skip=()):
    a1, p1 = sorted_state(s1)
    a2, p2 = sorted_state(s2)
    for k in AUTOMATON_FIELDS:
        if k in skip:
            continue
        assert np.array_equal(a1[k], a2[k]), k
    # compare the active pairs (linked and contacts) field by field; NEAR candidates carry
    # no state and depend on when the neighbour list was rebuilt
    act1, act2 = p1["state"] >= 0, p2["state"] >= 0
    for k, v in PAIR_FIELDS.items():
        if v[2] == "derived":
            continue
        assert np.array_equal(p1[k][act1], p2[k][act2]), k


def test_storage_order_permutation_bitwise():
    mat, s0 = _scene()
    rng = np.random.default_rng(11)
    ref = _clone(s0)
    perm = _clone(s0, rng.permutation(s0.n), rng.permutation(s0.npairs))
    assert not np.array_equal(perm.a["gid"], ref.a["gid"])
    dt = ref.stable_dt(0.5)
    for _ in range(200):
        ref.step(dt)
        perm.step(dt)
    # the scene exercises every stage
    assert ref.n_broken > 0 and ref.n_bonded > 0
    assert np.any(ref.a["eps_p"] > 0)
    assert ref.pair_count()["contact"] > 0
    assert ref.n_rebuilds > 1
    _assert_bitwise_equal(ref, perm)


def test_driver_equals_stage_by_stage():
    mat, s0 = _scene()
    a = _clone(s0)
    b = _clone(s0, np.random.default_rng(5).permutation(s0.n))
    dt = a.stable_dt(0.5)
    for _ in range(200):
        a.step(dt)
    b.run(200, dt)
    _assert_bitwise_equal(a, b)
    assert a.n_broken == b.n_broken and a.n_bonded == b.n_bonded


def test_checkpoint_round_trip():
    """state_dict() -> from_state_dict() in the middle of the run continues bitwise
    identically (work arrays and the neighbour list are rebuilt, not stored)."""
    mat, s0 = _scene()
    a = _clone(s0)
    dt = a.stable_dt(0.5)
    a.run(100, dt)
    b = MCASystem.from_state_dict(a.state_dict())
    a.run(100, dt)
    b.run(100, dt)
    # xb/yb (positions at the last neighbour rebuild) differ: the restart rebuilds the list
    _assert_bitwise_equal(a, b, skip=("xb", "yb"))
    assert a.nstep == b.nstep == 200


def test_owned_ghost_split_of_plastic_return():
    """MPI recipe for stage (d), emulated serially: process only the first half of the
    automata ("owned"), take rsm/rM of the others ("ghosts") from their owner (here: a full
    serial run) and apply them with stage_ghost_return -> pair halves bitwise identical."""
    mat, s0 = _scene()
    full = _clone(s0)
    dt = full.stable_dt(0.5)
    full.run(150, dt)
    part = _clone(full)
    for s in (full, part):
        s.stage_kinematics(dt)
        s.stage_mean_stress()
        s.stage_pair_update()
    n_owned = part.n // 2
    full.stage_automaton_stress()
    assert np.any(full.a["rM"][n_owned:] != 1.0)        # ghosts really yield in this step
    part.stage_automaton_stress(n_owned=n_owned)
    part.a["rsm"][n_owned:] = full.a["rsm"][n_owned:]   # the halo exchange
    part.a["rM"][n_owned:] = full.a["rM"][n_owned:]
    part.stage_ghost_return(n_owned)
    pf, pp = sorted_state(full)[1], sorted_state(part)[1]
    af, ap = pf["state"] >= 0, pp["state"] >= 0
    for k in ("gid_i", "gid_j", "sig_ij", "sig_ji", "tau_ij", "tau_ji"):
        assert np.array_equal(pf[k][af], pp[k][ap]), k
