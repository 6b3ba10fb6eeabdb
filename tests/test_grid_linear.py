"""Linear-elastic grid zones (``model = "linear"``, hpc_mca.grid.linear): the range-of-validity
bound against the Wilkins zone, the stop, plane-wave speeds, and the seam to Lagrangian zones."""
import numpy as np
import pytest

from helpers import read_sensors, run_inprocess, xcorr_lag
from hpc_mca.engine.runner import SimulationError
from hpc_mca.grid import dispersion
from hpc_mca.grid import layout as L
from hpc_mca.grid.kernels import zone_update_kernel
from hpc_mca.grid.linear import (ERR_LINEAR_RANGE, GRADIENT_LIMIT, linear_zone_kernel,
                                 tuned_stiffness)
from hpc_mca.grid.part import GridPart, PartGeometry

E, NU, RHO = 210e9, 0.3, 7800.0
G = E / (2 * (1 + NU))
K = E / (3 * (1 - 2 * NU))
M = K + 4 * G / 3                       # P-wave modulus lambda + 2G
CP = np.sqrt(M / RHO)                   # plane strain: 6020.2 m/s
CS = np.sqrt(G / RHO)                   # 3217.9 m/s
MATS = np.array([[RHO, G, K, np.inf, 0.0, CP]])
H = 1e-3


# --------------------------------------------------------------------------- the g^2 bound
def _one_zone():
    geom = PartGeometry(0, 0.0, 0.0, H, 1, 1, False, np.zeros((1, 1), dtype=np.int32))
    return GridPart.standalone(geom, MATS)


_CORNERS = [(1, 0), (2, 0), (2, 1), (1, 1)]          # local node (i, j) of corners 1..4
_REF = np.array([[0.0, 0.0], [H, 0.0], [H, H], [0.0, H]])


def _stress(z):
    """(sigma_xx, sigma_yy, sigma_xy) of the single zone (deviator minus pressure)."""
    p = z[L.Z_P, 1, 0]
    return np.array([z[L.Z_SXX, 1, 0] - p, z[L.Z_SYY, 1, 0] - p, z[L.Z_SXY, 1, 0]])


def _wilkins(A, n_steps=400):
    """Wilkins zone driven along u = t A X, t: 0 -> 1, in n_steps steps (constant velocity
    A X per unit time: the deformation gradient ends at I + A)."""
    part = _one_zone()
    err = np.zeros(5, dtype=np.int64)
    dt = 1.0 / n_steps
    for n in range(n_steps):
        for (i, j), X in zip(_CORNERS, _REF):
            v = A @ X
            part.nodes[L.N_VX:L.N_VY + 1, i, j] = v
            part.nodes[L.N_DX:L.N_DY + 1, i, j] = (n + 1) * dt * v
        zone_update_kernel(part.nodes, part.zones, MATS, H, dt, 0.0, 0.0, 0.0, err)
    assert err[0] == 0
    return _stress(part.zones)


def _linear(A):
    """Linear zone at the displacement u = A X (one update: its stress is total)."""
    part = _one_zone()
    err = np.zeros(5, dtype=np.int64)
    for (i, j), X in zip(_CORNERS, _REF):
        part.nodes[L.N_DX:L.N_DY + 1, i, j] = A @ X
        part.nodes[L.N_VX:L.N_VY + 1, i, j] = 0.0
    linear_zone_kernel(part.nodes, part.zones, MATS, H, 1e-9, 0.0, 1, 2, 0, 1, err)
    return _stress(part.zones), err


# gradients with |A_ij| <= 1: uniaxial, shear with rotation, mixed
SHAPES = [np.array([[1.0, 0.0], [0.0, 0.0]]),
          np.array([[0.0, 1.0], [0.0, 0.0]]),
          np.array([[0.6, -1.0], [0.4, -0.8]])]


@pytest.mark.parametrize("A", SHAPES, ids=["uniaxial", "simple_shear", "mixed"])
def test_linear_zone_within_g2_of_wilkins(A):
    # grid.linear's bound: along a deformation path with max |du_i/dx_j| = g the linear
    # zone's stress differs from the hypoelastic Wilkins zone's by at most 3 M g^2 (the
    # neglected quadratic strain and Jaumann terms); the difference must be second order:
    # halving g divides it by ~4 (3..5 allows the O(g^3) rest and the Wilkins zone's own
    # O(1/n_steps) time-integration error, ~1e-3 of the difference here)
    diffs = []
    for g in (GRADIENT_LIMIT, GRADIENT_LIMIT / 2):
        s_lin, err = _linear(g * A)
        assert err[0] == 0
        s_w = _wilkins(g * A)
        d = np.abs(s_lin - s_w).max()
        assert d <= 3 * M * g * g, (g, d / (M * g * g))
        # and first order they agree (the linear part of both is C : eps)
        assert np.abs(s_lin).max() > 100 * d
        diffs.append(d)
    assert 3.0 < diffs[0] / diffs[1] < 5.0, diffs


def test_linear_zone_flags_gradient_beyond_limit():
    _, err = _linear(1.01 * GRADIENT_LIMIT * SHAPES[1])
    assert err[0] == ERR_LINEAR_RANGE and (err[1], err[2]) == (1, 0)
    _, err = _linear(0.99 * GRADIENT_LIMIT * SHAPES[1])
    assert err[0] == 0


def test_tuned_stiffness_keeps_step_and_cuts_rayleigh_error():
    # the tuned hourglass stiffness must not lower the stable step below h / c_p (the
    # kernel reports h / c_p) and must cut the surface wave's phase error at 51 zones per
    # lambda_S, Courant 0.5, at least tenfold against H = 0 (the module states -0.11 % ->
    # < 0.001 %); dimensionless units of grid.dispersion (G = rho = h = 1)
    c = 0.5
    hs = tuned_stiffness(1.0, K / G, c)
    cp = np.sqrt(M / G)
    assert 2.0 / dispersion.max_frequency(NU, hs) >= 1.0 / cp * (1 - 1e-9)
    e0 = dispersion.rayleigh_error(NU, 51, 0.0, c)
    e1 = dispersion.rayleigh_error(NU, 51, hs, c)
    assert abs(e1) < 0.1 * abs(e0), (e0, e1)


# --------------------------------------------------------------------------- whole jobs
def column_job(component, freq, end, ny=400, linear_rows=(0, 400), sensors=(100, 300),
               courant=0.5, extra=""):
    """Periodic-x strip 4 zones wide; rows [linear_rows) are a model = "linear" block, the
    rest Lagrangian; Ricker velocity on the bottom; sensors at the given rows."""
    other = "vx = 0.0" if component == "vy" else "vy = 0.0"
    blocks = []
    for name, (j0, j1), model in (("below", (0, linear_rows[0]), "lagrangian"),
                                  ("far", linear_rows, "linear"),
                                  ("above", (linear_rows[1], ny), "lagrangian")):
        if j1 > j0:
            blocks.append(f"""
[[blocks]]
name = "{name}"
kind = "grid"
model = "{model}"
material = "steel"
x = [0.0, {4 * H}]
y = [{j0 * H}, {j1 * H}]
cell = {H}""")
    sens = "".join(f"""
[[sensors]]
name = "s{r}"
x = {2 * H}
y = {r * H}""" for r in sensors)
    return f"""
[time]
end = {end}
courant = {courant}
[domain]
periodic_x = true
[[materials]]
name = "steel"
density = {RHO}
young = {E}
poisson = {NU}
{"".join(blocks)}
[[boundaries]]
side = "bottom"
type = "velocity"
{component} = {{ type = "ricker", amplitude = 1.0e-3, frequency = {freq}, delay = {1.5 / freq} }}
{other}
{extra}
{sens}
"""


def _uniform(ds, component):
    t = ds.time.values
    dt = 0.25 * (t[1] - t[0])
    tu = np.arange(t[0], t[-1], dt)
    rec = np.stack([np.interp(tu, t, ds[component].values[:, s])
                    for s in range(ds[component].shape[1])], axis=1)
    return tu, rec, dt


@pytest.mark.parametrize("wave,component,speed", [("P", "vy", CP), ("S", "vx", CS)])
def test_plane_wave_speed_linear_block(tmp_path, wave, component, speed):
    # dominant wavelength 40 zones along a grid axis: there the linear zone is the
    # one-point zone's three-point stencil (a plane wave along y has no hourglass part),
    # phase error -(kh)^2/24 + leapfrog (C kh)^2/24 ~ -0.1 % (grid.dispersion), so the
    # 0.5 % bar of the Wilkins test applies; a wrong modulus or force sign misses it by far
    freq = speed / (40 * H)
    t_end = (300 * H) / speed + 3.0 / freq
    sim = run_inprocess(column_job(component, freq, t_end), tmp_path)
    ds = read_sensors(sim.out_dir)
    _, rec, dt = _uniform(ds, component)
    lag = xcorr_lag(rec[:, 0], rec[:, 1], dt)
    measured = 200 * H / lag
    err = measured / speed - 1.0
    predicted = dispersion.plane_wave_error(NU, wave, 40, np.pi / 2, 0.0, 0.5)
    assert abs(err) < 5e-3, f"{wave}: {measured:.2f} m/s vs {speed:.2f} ({err:+.3%})"
    # the broadband pulse's delay matches the Bloch prediction at its dominant wavelength
    # to within 0.3 % (the Ricker spectrum spreads over ~20-80 zones per wavelength)
    assert abs(err - predicted) < 3e-3, (err, predicted)
    # a linear zone has no geometric coupling at all: the transverse component stays 0
    cross = ds["vx" if component == "vy" else "vy"].values
    assert np.abs(cross).max() < 1e-12 * np.abs(rec).max()


@pytest.mark.parametrize("component,speed", [("vy", CP), ("vx", CS)])
def test_wave_crosses_linear_lagrangian_seam(tmp_path, component, speed):
    # a pulse runs up a Lagrangian strip into a linear block (rows 200..400) of the same
    # material: the two zone models share the stencil to first order, so nothing may
    # reflect at the seam but the Lagrangian zone's O(strain) geometric terms (strain
    # ~ 1e-3 m/s / c ~ 3e-7). The sensor at row 100 sees the incident pulse first; the
    # seam echo would arrive 200 rows later, before the top's (600 rows). Bar: 1e-4 of
    # the incident peak, ~300x the geometric terms, while a wrong seam (a zone model
    # with forces off by a factor or a sign, or nodes not shared) reflects O(1).
    freq = speed / (40 * H)
    width = 1.5 / freq                     # Ricker half-duration around its delay, s
    t_end = (100 + 2 * 100) * H / speed + 2 * width + 1.0 / freq
    sim = run_inprocess(column_job(component, freq, t_end, linear_rows=(200, 400),
                                   sensors=(100, 300),
                                   extra="[grid]\nviscosity_quadratic = 0.0\n"
                                         "viscosity_linear = 0.0"), tmp_path)
    ds = read_sensors(sim.out_dir)
    tu, rec, dt = _uniform(ds, component)
    t_inc = 100 * H / speed + 1.5 / freq          # the incident peak at row 100
    t_echo = 300 * H / speed + 1.5 / freq         # a seam echo's peak at row 100
    incident = np.abs(rec[np.abs(tu - t_inc) < width, 0]).max()
    echo = np.abs(rec[np.abs(tu - t_echo) < width, 0]).max()
    assert echo < 1e-4 * incident, echo / incident
    # and it went through: the transmitted pulse at row 300 (in the linear block) keeps
    # its amplitude to within the dispersion's spreading over 200 rows (< 2 %)
    t_tr = 300 * H / speed + 1.5 / freq
    transmitted = np.abs(rec[np.abs(tu - t_tr) < width, 1]).max()
    assert abs(transmitted / incident - 1.0) < 0.02, transmitted / incident


def test_linear_zone_out_of_range_stops_with_zone_named(tmp_path):
    # 20 m/s pushed into steel is a strain of 20 / c_p = 3.3e-3 > GRADIENT_LIMIT: the run
    # must stop with the one-line message naming the zone, not run on with a wrong model
    text = column_job("vy", 1.0e5, 2e-6, ny=40, linear_rows=(0, 40), sensors=(20,))
    text = text.replace('vy = { type = "ricker", amplitude = 1.0e-3, frequency = 100000.0, '
                        'delay = 1.5e-05 }', "vy = 20.0")
    assert "vy = 20.0" in text
    with pytest.raises(SimulationError) as info:
        run_inprocess(text, tmp_path)
    msg = str(info.value)
    assert "linear zone beyond its small-strain range" in msg, msg
    assert "zone (i=" in msg and "model = \"lagrangian\"" in msg and "\n" not in msg
    # the same job with Wilkins zones runs through (the stop is the linear zone's range)
    run_inprocess(text.replace('model = "linear"', 'model = "lagrangian"'), tmp_path,
                  out="lag")


def test_tuned_table_matches_the_bloch_analysis():
    # grid.linear's coefficient table row for nu = 0.3 is tuned_coefficients(0.3) (a stale
    # table after a change of the zone fails). Bar 2e-3 on H/G (0.3 % of a): the Rayleigh
    # error is ~ -0.108 % (1 - H/a) at 51 zones/lambda_S, so 2e-3 in H moves it by < 4e-6,
    # 1/300 of the untuned error; the table's rows were taken with other Richardson points
    from hpc_mca.grid.linear import _A, _B, _NU
    a, b = dispersion.tuned_coefficients(NU)
    k = int(np.argmin(np.abs(_NU - NU)))
    assert abs(_A[k] - a) < 2e-3 and abs(_B[k] - b) < 2e-3, (a, b, _A[k], _B[k])


def _quad_job(models):
    """2 x 2 grid blocks of 2 x 2 zones each, models (lower left, lower right, upper left,
    upper right)."""
    from hpc_mca.config import parse_job
    txt = ('[time]\nsteps = 1\ncourant = 0.5\n[[materials]]\nname = "steel"\n'
           'density = 7800.0\nyoung = 210e9\npoisson = 0.3\n')
    for (x0, y0), m in zip(((0, 0), (2, 0), (0, 2), (2, 2)), models):
        txt += (f'[[blocks]]\nkind = "grid"\nmodel = "{m}"\nmaterial = "steel"\n'
                f'x = [{x0 * H}, {(x0 + 2) * H}]\ny = [{y0 * H}, {(y0 + 2) * H}]\n'
                f'cell = {H}\n')
    return parse_job(txt)


def test_linear_zones_of_a_part_are_one_rectangle():
    # the part table holds one rectangle of linear zones per grid part (grid.linear):
    # the bottom row of blocks gives zones [0, 4) x [0, 2); a checkerboard is refused
    # with a one-line error naming the blocks' place
    from hpc_mca.scenes.build import SceneError, grid_parts
    lin, lag = "linear", "lagrangian"
    (part,) = grid_parts(_quad_job((lin, lin, lag, lag)))
    assert part.linear == (0, 4, 0, 2)
    (part,) = grid_parts(_quad_job((lag,) * 4))
    assert part.linear == (0, 0, 0, 0)
    with pytest.raises(SceneError) as info:
        grid_parts(_quad_job((lin, lag, lag, lin)))
    assert "do not form one rectangle" in str(info.value) and "\n" not in str(info.value)


def _seam_job(h=2e-3, nx=60, ny=24):
    """Half-plane, Lagrangian for x < 0 and linear for x > 0, a Ricker line load on the
    surface at x = -4 h, surface sensors both sides of the seam."""
    xl, xr = -nx // 2 * h, nx // 2 * h
    txt = ('[time]\nsteps = 150\ncourant = 0.5\n[[materials]]\nname = "steel"\n'
           'density = 7800.0\nyoung = 210e9\npoisson = 0.3\n')
    for name, a, b, m in (("near", xl, 0.0, "lagrangian"), ("far", 0.0, xr, "linear")):
        txt += (f'[[blocks]]\nname = "{name}"\nkind = "grid"\nmodel = "{m}"\n'
                f'material = "steel"\nx = [{a}, {b}]\ny = [{-ny * h}, 0.0]\ncell = {h}\n')
    txt += ('[[boundaries]]\nside = "top"\ntype = "traction"\n'
            f'range = [{-5 * h}, {-3 * h}]\n'
            'ty = { type = "ricker", amplitude = -1.0e8, frequency = 1.25e5, '
            'delay = 1.2e-5 }\n')
    for k, x in enumerate((-20 * h, -2 * h, 6 * h, 20 * h)):
        txt += f'[[sensors]]\nname = "s{k}"\nx = {x}\ny = 0.0\n'
    return txt + "[output]\nsensor_interval = 1\n"


def test_linear_block_bitwise_on_two_ranks(tmp_path):
    # a Lagrangian/linear half-plane on 1 and 2 ranks (the strip boundary falls inside
    # one of the blocks, so each rank maps the global linear rectangle to its own local
    # columns): the records must be bitwise the same, as for every grid job
    from helpers import run_cli
    (tmp_path / "job.toml").write_text(_seam_job())
    recs = []
    for ranks, out in ((1, "r1"), (2, "r2")):
        res = run_cli(["run", "job.toml", "--out", out], ranks=ranks, cwd=tmp_path)
        assert res.returncode == 0, res.stderr[-2000:]
        ds = read_sensors(str(tmp_path / out))
        recs.append((ds.vx.values, ds.vy.values))
    assert np.abs(recs[0][1]).max() > 0.0                # the load reached the sensors
    assert np.array_equal(recs[0][0], recs[1][0]) and np.array_equal(recs[0][1], recs[1][1])
