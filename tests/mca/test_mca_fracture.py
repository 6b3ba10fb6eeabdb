"""Uniaxial tension bar with fracture (docs/theory.md#fracture).

Bar along x, periodic in y (so the interior is in uniaxial *strain*: sigma_yy = sigma_zz =
beta sigma_xx, beta = lambda/(lambda+2G)), end columns coupled and pulled apart at constant
velocity after a smooth ramp, grips (4 automata deep, unbreakable) at both ends, a one
automaton wide weak band in the middle, the rest of the bar twice as strong.

Predicted breaking stress sigma_xx = s_b from the criterion on that stress state:
  Drucker-Prager: 0.5(a+1) s_int + 1.5(a-1) s_mean = sigma_c with s_int = (1-beta) s,
                  s_mean = (1+2 beta) s/3, a = sigma_c/sigma_t;
  stress intensity: s_int = (1-beta) s = sigma_crit.
"""
import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from hpc_mca.mca import MCASystem, Material, make_packing


def _material(crit, strength, nu=0.3):
    if crit == "drucker_prager":
        return Material.from_G_nu(1.0, nu, 1.0, fracture=crit, sigma_t=strength,
                                  sigma_c=3.0 * strength)
    return Material.from_G_nu(1.0, nu, 1.0, fracture=crit, sigma_crit=strength)


def _s_break(mat):
    beta = mat.lam / mat.M
    if mat.fracture == "drucker_prager":
        a = mat.sigma_c / mat.sigma_t
        return mat.sigma_c / (0.5 * (a + 1) * (1 - beta) + 0.5 * (a - 1) * (1 + 2 * beta))
    return mat.sigma_crit / (1 - beta)


@pytest.mark.parametrize("kind", ("square", "hex_x"))
@pytest.mark.parametrize("crit", ("drucker_prager", "stress_intensity"))
def test_tension_bar_breaks_at_strength(kind, crit):
    st = 1e-3
    weak = _material(crit, st)
    strong = _material(crit, 2.0 * st)
    grip = Material.from_G_nu(1.0, 0.3, 1.0)
    nx, ny = 25, 4
    pk = make_packing(kind, nx, ny, 1.0, periodic=(False, True))
    x = pk.x
    xl, xr = x.min(), x.max()
    xm = 0.5 * (xl + xr)
    pk.mat[:] = 1
    pk.mat[np.abs(x - xm) < 0.5 + 1e-9] = 0
    pk.mat[(x < xl + 3.6) | (x > xr - 3.6)] = 2
    s = MCASystem([weak, strong, grip], pk)
    left, right = np.isclose(x, xl), np.isclose(x, xr)
    s.a["coupled"][left | right] = 1
    n0, mass0 = s.n, s.total_mass()
    links0 = set(zip(s.p["gid_i"], s.p["gid_j"]))     # all initial pairs are linked

    sb = _s_break(weak)
    L = xr - xl
    cp = weak.cp
    t_break = 40 * L / cp                   # quasi-static: break after ~40 transit times
    v0 = sb / weak.M * L / (2 * t_break)
    t_ramp = 10 * L / cp
    dt = s.stable_dt(0.5)
    Ly = s.box.H[1, 1]
    s_prev, s_at_break, step_break = 0.0, None, None
    while True:
        t = s.time
        v = v0 * (0.5 * (1 - np.cos(np.pi * t / t_ramp)) if t < t_ramp else 1.0)
        s.a["vx"][left] = -v
        s.a["vx"][right] = v
        nb = s.n_broken
        s.step(dt, advance_coupled=True)
        s_app = -np.sum(s.a["fx"][right]) / Ly     # force holding the right grip / area
        if nb == 0 and s.n_broken > 0:
            s_at_break, step_break = s_prev, s.nstep
        s_prev = s_app
        if step_break is not None and s.nstep > step_break + 300:
            break
        assert s.nstep < 20000, "bar did not break"
    # Breaking stress: loading is quasi-static (dynamic overshoot of the smooth ramp < 0.1 %),
    # the grip perturbation of the mean-stress closure (surface automata, W != 2) has decayed
    # to < 0.2 % at 4 automata, one step adds s_b/2500: 1 % tolerance (measured 0.1-0.2 %).
    assert abs(s_at_break / sb - 1) < 0.01
    # exactly the links touching the weak band broke, nothing else: the strong part has a
    # factor 2 margin against the release waves (the sudden cut makes the fragments ring
    # between about +s_b and -s_b, with a ~20 % lattice (Gibbs-type) overshoot of the step)
    p = s.p
    linked_now = set(zip(p["gid_i"][p["state"] == 1], p["gid_j"][p["state"] == 1]))
    broken = links0 - linked_now
    wk = set(s.a["gid"][s.a["mat"] == 0])
    expected = {k for k in links0 if k[0] in wk or k[1] in wk}
    assert broken == expected
    assert s.n_broken == len(broken)
    if kind == "square":
        assert len(broken) == 3 * ny     # 2 horizontal + 1 vertical link per weak automaton
    # the bar is cut: the two grips are no longer connected through linked pairs
    lk = p["state"] == 1
    g = coo_matrix((np.ones(lk.sum()), (p["i"][lk], p["j"][lk])), shape=(s.n, s.n))
    _, lab = connected_components(g, directed=False)
    assert lab[np.where(left)[0][0]] != lab[np.where(right)[0][0]]
    # unlinked pairs across the crack carry no tension
    assert np.all(p["sig_ij"][p["state"] == 0] <= 0) and np.all(p["sig_ji"][p["state"] == 0] <= 0)
    # no automaton is created or destroyed; mass is untouched
    assert s.n == n0 and s.total_mass() == mass0
    print(f"{kind} {crit}: s_app/s_b at break = {s_at_break / sb:.5f}, broken links = {s.n_broken}")
