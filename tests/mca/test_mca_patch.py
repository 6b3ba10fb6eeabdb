"""Patch tests of the many-body MCA pair law (docs/theory.md#mean-stress-increment, #why-both-wave-speeds-are-right, #verification-problems).

Periodic lattices, every automaton uniform ("interior", W = 2), so the discrete scheme must
reproduce Hooke's law exactly (to round-off) for an affine increment.
"""
import numpy as np
import pytest

from hpc_mca.mca import MCASystem, Material
from hpc_mca.mca.verify import periodic_lattice

KINDS = ("square", "hex_x", "hex_y")
NUS = (0.2, 0.3, 0.4)


def _lattice(kind, nu, D=None, n=6):
    mat = Material.from_G_nu(1.0, nu, 1.0, D=D)
    s = MCASystem(mat, periodic_lattice(kind, n, n), contacts=False)
    s.a["coupled"][:] = 1           # translations prescribed; rotations integrated
    return mat, s


def _one_affine_step(s, E, spin=0.0, dt=1.0):
    """One step from the reference configuration with the *linear* affine increment
    du = (E + W) x, W = [[0, -spin], [spin, 0]]: r_prev = r (1 - n.E.n) so that
    dh = r n.E.n exactly, V = (E + W) x / dt (periodic images: Hdot = (E + W) H / dt) and
    omega = spin / dt (automata rotate with the material)."""
    L = (np.asarray(E, float) + np.array([[0.0, -spin], [spin, 0.0]])) / dt
    a, p = s.a, s.p
    a["vx"][:] = L[0, 0] * a["x"] + L[0, 1] * a["y"]
    a["vy"][:] = L[1, 0] * a["x"] + L[1, 1] * a["y"]
    a["omega"][:] = spin / dt
    s.set_box(Hdot=L @ s.box.H)
    dx, dy = s.box.min_image(a["x"][p["j"]] - a["x"][p["i"]], a["y"][p["j"]] - a["y"][p["i"]])
    r = np.hypot(dx, dy)
    nx, ny = dx / r, dy / r
    nen = E[0][0] * nx * nx + 2 * E[0][1] * nx * ny + E[1][1] * ny * ny
    p["r_prev"][:] = r * (1.0 - nen)
    s.step(dt)


# relative tolerance of the linear patch tests: every quantity is a short sum of O(1)
# products (errors ~1e-16 relative); the only cancellation is dh = r - r_prev with
# |dh|/r ~ 1e-3, which costs a factor 1e3 -> ~1e-13. 1e-10 leaves a wide margin.
TOL = 1e-10


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("nu", NUS)
@pytest.mark.parametrize("direction", ("x", "y"))
def test_uniaxial_strain_linear(kind, nu, direction):
    mat, s = _lattice(kind, nu)
    eps = 1e-3
    E = [[eps, 0.0], [0.0, 0.0]] if direction == "x" else [[0.0, 0.0], [0.0, eps]]
    _one_affine_step(s, E)
    a = s.a
    s_par, s_perp = (a["sxx"], a["syy"]) if direction == "x" else (a["syy"], a["sxx"])
    ref = mat.M * eps
    assert np.max(np.abs(s_par / ref - 1.0)) < TOL
    assert np.max(np.abs(s_perp / (mat.lam * eps) - 1.0)) < TOL
    assert np.max(np.abs(a["szz"] / (mat.lam * eps) - 1.0)) < TOL
    assert np.max(np.abs(a["sxy"])) < TOL * ref
    # uniform state: no net force or torque on any automaton
    assert np.max(np.abs(a["fx"])) < TOL * ref and np.max(np.abs(a["fy"])) < TOL * ref
    assert np.max(np.abs(a["tq"])) < TOL * ref


@pytest.mark.parametrize("kind", KINDS)
def test_notation_trap_is_detected(kind):
    """With D = 1 - 2G/K_bulk (the misread coefficient, section 1.4) the P modulus comes
    out as (K + 4G)/3 (-41 % at nu = 0.3): the patch test above must be able to see it."""
    nu = 0.3
    m0 = Material.from_G_nu(1.0, nu, 1.0)
    mat, s = _lattice(kind, nu, D=1.0 - 2.0 * m0.G / m0.K)
    eps = 1e-3
    _one_affine_step(s, [[eps, 0.0], [0.0, 0.0]])
    ratio = s.a["sxx"].mean() / (m0.M * eps)
    assert abs(ratio - (m0.K + 4 * m0.G) / 3 / m0.M) < 1e-10
    assert ratio < 0.7


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("nu", NUS)
def test_simple_shear_linear(kind, nu):
    """u = gamma y: E_xy = gamma/2, material spin -gamma/2. sigma_xy = G gamma, no normal
    stress, zero torque, so the automata keep rotating with the material: theta = -gamma/2."""
    mat, s = _lattice(kind, nu)
    g = 1e-3
    _one_affine_step(s, [[0.0, 0.5 * g], [0.5 * g, 0.0]], spin=-0.5 * g)
    a = s.a
    assert np.max(np.abs(a["sxy"] / (mat.G * g) - 1.0)) < TOL
    for k in ("sxx", "syy", "szz"):
        assert np.max(np.abs(a[k])) < TOL * mat.G * g
    assert np.max(np.abs(a["tq"])) < TOL * mat.G * g
    assert np.max(np.abs(a["theta"] / (-0.5 * g) - 1.0)) < TOL


class _Affine:
    """Drives every automaton (all coupled) and the periodic cell with x = F(t) X."""

    def __init__(self, s):
        self.s = s
        self.X = np.vstack([s.a["x"], s.a["y"]]).copy()
        self.H0 = s.box.H.copy()
        self.F = np.eye(2)

    def step(self, F_new, dt, velocity=None):
        s = self.s
        x = F_new @ self.X
        v = (F_new - self.F) @ self.X / dt if velocity is None else velocity(x)
        s.a["x"][:], s.a["y"][:] = x
        s.a["vx"][:], s.a["vy"][:] = v
        Hn = F_new @ self.H0
        Hd = (F_new - self.F) @ self.H0 / dt if velocity is None else velocity(Hn)
        s.set_box(Hn, Hd)
        self.F = F_new
        s.step(dt)


def test_uniaxial_strain_finite_square_exact():
    """Square lattice stretched to 1 % in 200 steps by real positions: the pair law is
    hypoelastic in the accumulated pair strain eps_acc = sum dq/q, and for the square lattice
    (pairs do not rotate) sigma_xx = (lambda+2G) eps_acc, sigma_yy = sigma_zz = lambda eps_acc
    hold to round-off (tolerance 1e-10 as above; 200 accumulated increments add ~1e-14)."""
    mat, s = _lattice("square", 0.3)
    drv = _Affine(s)
    dt = s.stable_dt(0.5)     # rotations are integrated: respect the rotational limit
    for k in range(1, 201):
        drv.step(np.diag([1.0 + 0.01 * k / 200, 1.0]), dt)
    p = s.p
    horiz = np.abs(p["ny"]) < 0.5
    e_acc = p["eps_ij"][horiz]
    assert np.ptp(e_acc) < 1e-15
    e = e_acc[0]
    assert abs(e - np.log(1.01)) < 1e-6       # midpoint-like sum of dh/(2q): log strain to O(de^2)
    a = s.a
    assert np.max(np.abs(a["sxx"] / (mat.M * e) - 1)) < TOL
    assert np.max(np.abs(a["syy"] / (mat.lam * e) - 1)) < TOL
    assert np.max(np.abs(a["szz"] / (mat.lam * e) - 1)) < TOL


@pytest.mark.parametrize("kind", ("hex_x", "hex_y"))
def test_uniaxial_strain_finite_hex(kind):
    """Hex lattices stretched to eps = 1e-4 by real positions: the inclined pairs rotate, so
    the hypoelastic response differs from linear Hooke by O(eps) relative (geometric
    nonlinearity). Tolerance 3 eps = 3e-4 (measured deviation ~ eps)."""
    mat, s = _lattice(kind, 0.3)
    drv = _Affine(s)
    eps = 1e-4
    dt = s.stable_dt(0.5)
    for k in range(1, 51):
        drv.step(np.diag([1.0 + eps * k / 50, 1.0]), dt)
    a = s.a
    assert np.max(np.abs(a["sxx"] / (mat.M * eps) - 1)) < 3 * eps
    assert np.max(np.abs(a["syy"] / (mat.lam * eps) - 1)) < 3 * eps
    assert np.max(np.abs(a["szz"] / (mat.lam * eps) - 1)) < 3 * eps


def _rigid_rotation(s, drv, omega, nsteps, dt):
    """Rotate the (periodic) configuration rigidly by omega*nsteps*dt; velocities are the
    rigid-body velocities omega e_z x R at the current positions and the automata spin with
    omega, so the contact-point slip dl vanishes identically."""
    F0 = drv.F.copy()
    s.a["omega"][:] = omega

    def vel(x):
        return omega * np.vstack([-x[1], x[0]])

    for k in range(1, nsteps + 1):
        c, sn = np.cos(omega * k * dt), np.sin(omega * k * dt)
        drv.step(np.array([[c, -sn], [sn, c]]) @ F0, dt, velocity=vel)


@pytest.mark.parametrize("kind", KINDS)
def test_rigid_rotation_no_stress(kind):
    """A rigid rotation by 90 degrees creates no stress: |sigma| < 1e-12 G (round-off of
    r and q sums over 400 steps)."""
    mat, s = _lattice(kind, 0.3)
    drv = _Affine(s)
    dt = s.stable_dt(0.5)
    _rigid_rotation(s, drv, omega=np.pi / 2 / 400 / dt, nsteps=400, dt=dt)
    for k in ("sxx", "syy", "sxy", "szz"):
        assert np.max(np.abs(s.a[k])) < 1e-12 * mat.G
    assert np.allclose(s.a["theta"], np.pi / 2, rtol=1e-12)


@pytest.mark.parametrize("kind", KINDS)
def test_rigid_rotation_rotates_stress(kind):
    """Pre-stress by a real uniaxial stretch (eps = 1e-3), then rotate rigidly by 90 deg:
    the Love stress must rotate with the body, new sigma_yy = old sigma_xx etc. The pair
    stresses live in the pair frame, so this holds to round-off (tolerance 1e-10 rel.)."""
    mat, s = _lattice(kind, 0.3)
    drv = _Affine(s)
    dt = s.stable_dt(0.5)
    for k in range(1, 21):
        drv.step(np.diag([1.0 + 1e-3 * k / 20, 1.0]), dt)
    before = {k: s.a[k].copy() for k in ("sxx", "syy", "sxy", "szz")}
    _rigid_rotation(s, drv, omega=np.pi / 2 / 300 / dt, nsteps=300, dt=dt)
    ref = np.max(np.abs(before["sxx"]))
    assert np.max(np.abs(s.a["syy"] - before["sxx"])) < 1e-10 * ref
    assert np.max(np.abs(s.a["sxx"] - before["syy"])) < 1e-10 * ref
    assert np.max(np.abs(s.a["sxy"] + before["sxy"])) < 1e-10 * ref
    assert np.max(np.abs(s.a["szz"] - before["szz"])) < 1e-10 * ref


@pytest.mark.parametrize("kind", ("square", "hex_x"))
def test_simple_shear_rotation_dynamic(kind):
    """Simple shear ramped smoothly to gamma = 1e-4 (translations prescribed, rotations free
    from the torques, omega(0) = 0): the automata must follow the material rotation
    theta = -gamma/2. The rotational mode is an undamped oscillator with period ~ 2.5
    (d/c_s); a ramp with zero rate at both ends over 4000 steps (~300 periods) leaves a
    residual oscillation of relative size <~ (T_rot/T_ramp)^2 ~ 1e-5 (measured 2e-9);
    finite-strain terms are O(gamma) = 1e-4 relative for sigma_xy (measured 4e-9).
    Tolerance 1e-5 relative for both."""
    mat, s = _lattice(kind, 0.3)
    drv = _Affine(s)
    dt = s.stable_dt(0.5)
    g0, n = 1e-4, 4000
    for k in range(1, n + 1):
        t = k / n
        g = g0 * (t - np.sin(2 * np.pi * t) / (2 * np.pi))
        drv.step(np.array([[1.0, g], [0.0, 1.0]]), dt)
    a = s.a
    assert np.max(np.abs(a["theta"] / (-0.5 * g0) - 1.0)) < 1e-5
    assert np.max(np.abs(a["sxy"] / (mat.G * g0) - 1.0)) < 1e-5


@pytest.mark.parametrize("H", (0.0, 0.05))
@pytest.mark.parametrize("kind", ("square", "hex_x"))
def test_uniaxial_strain_plastic(kind, H):
    """Elastic-plastic uniaxial strain (von Mises, radial return on the automaton, 1.11):
    once yielding, sigma_int = Y0 + H eps_p, the mean stress keeps following K eps (plastic
    flow is deviatoric), sigma_xx - sigma_yy = Y and eps_p = 2G (eps - eps_y)/(3G + H).
    Square: exact in the accumulated pair strain (tolerance 1e-10 as above). Hex: the
    inclined pairs rotate, so the fabric sum_c w n n of the current normals differs from I by
    O(eps) = 3e-3; the stored stress is the Love sum of the corrected pair halves, which then
    sits on the yield surface only to O(eps |A - I|) (measured 7e-5): tolerance 1e-3 on
    sigma_int, 1e-2 on sigma_mean and eps_p (finite-strain terms also shift the onset)."""
    Y0 = 2e-3
    mat = Material.from_G_nu(1.0, 0.3, 1.0, Y0=Y0, H=H)
    s = MCASystem(mat, periodic_lattice(kind, 6, 6), contacts=False)
    s.a["coupled"][:] = 1
    drv = _Affine(s)
    dt = s.stable_dt(0.5)
    eps_end = 3e-3
    for k in range(1, 301):
        drv.step(np.diag([1.0 + eps_end * k / 300, 1.0]), dt)
    a = s.a
    Y = Y0 + H * a["eps_p"]
    assert np.all(a["eps_p"] > 0)
    assert np.max(np.abs(a["sint"] / Y - 1)) < (TOL if kind == "square" else 1e-3)
    if kind == "square":
        assert np.max(np.abs((a["sxx"] - a["syy"]) / Y - 1)) < TOL
        assert np.max(np.abs(a["syy"] - a["szz"])) < TOL * Y0
        e = s.p["eps_ij"][np.abs(s.p["ny"]) < 0.5][0]       # accumulated strain, as above
        assert np.max(np.abs(a["smean"] / (mat.K * e) - 1)) < TOL
        eps_y = Y0 / (2 * mat.G)                            # sigma_xx - sigma_yy = 2G eps
        assert np.max(np.abs(a["eps_p"] / (2 * mat.G * (e - eps_y) / (3 * mat.G + H)) - 1)) < 1e-6
    else:
        e = np.log(1 + eps_end)
        assert np.max(np.abs(a["smean"] / (mat.K * e) - 1)) < 1e-2
        eps_y = Y0 / (2 * mat.G)
        assert np.max(np.abs(a["eps_p"] / (2 * mat.G * (e - eps_y) / (3 * mat.G + H)) - 1)) < 1e-2
