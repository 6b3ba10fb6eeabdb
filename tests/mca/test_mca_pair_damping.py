"""Pair damping (mca.damping): exact mode decay factors, momentum, Galilean invariance, and
decomposition independence in a run."""
import os

import numpy as np
import pytest

from hpc_mca.mca import MCASystem, Material, make_packing
from hpc_mca.mca.damping import apply_pair_damping

N = 16
BETA_DT = 0.1


def _lattice(kind="square"):
    mat = Material.from_G_nu(1.0, 0.3, 1.0, damp=1.0)
    return MCASystem(mat, make_packing(kind, N, N, 1.0, periodic=(True, True)),
                     contacts=False)


def _index(s):
    """Integer lattice coordinates (i, j) of each automaton (d = 1, centres at k + 1/2)."""
    return (np.floor(s.a["x"]).astype(int), np.floor(s.a["y"]).astype(int))


def test_checkerboard_mode_decays_by_one_minus_two_beta_dt():
    # v = (-1)^(i+j) v0: each of the 4 linked partners moves the other way, so
    # dv = beta dt/4 * 4 * (-2 v) = -2 beta dt v (equal masses: m_ab = m)
    s = _lattice()
    i, j = _index(s)
    v0 = np.where((i + j) % 2 == 0, 1.0, -1.0)
    s.a["vx"][:] = v0
    s.a["vy"][:] = -0.5 * v0
    apply_pair_damping(s, s.n, BETA_DT)
    np.testing.assert_allclose(s.a["vx"], (1 - 2 * BETA_DT) * v0, rtol=1e-14)
    np.testing.assert_allclose(s.a["vy"], -0.5 * (1 - 2 * BETA_DT) * v0, rtol=1e-14)


@pytest.mark.parametrize("m", [1, 2, 5])
def test_plane_mode_decay_is_the_discrete_laplacian(m):
    # v = cos(k x), k = 2 pi m / N: left and right partners give 2 (cos kd - 1) v, the
    # upper and lower ones nothing: factor 1 - beta dt (1 - cos kd) / 2 (~ (kd)^2/4 for
    # long waves: what an artificial viscosity does)
    s = _lattice()
    k = 2 * np.pi * m / N
    v0 = np.cos(k * (s.a["x"] - 0.5))
    s.a["vy"][:] = v0
    apply_pair_damping(s, s.n, BETA_DT)
    np.testing.assert_allclose(s.a["vy"], (1 - BETA_DT * (1 - np.cos(k)) / 2) * v0,
                               atol=1e-15)


@pytest.mark.parametrize("kind", ["square", "hex_x"])
def test_momentum_exact_energy_down_and_galilean(kind):
    s = _lattice(kind)
    rng = np.random.default_rng(4)
    s.a["mass"][:] *= rng.uniform(0.5, 2.0, s.n)          # unequal masses: m_ab matters
    s.a["vx"][:] = 3.0 + rng.standard_normal(s.n)
    s.a["vy"][:] = -1.0 + rng.standard_normal(s.n)
    m = s.a["mass"]
    p0 = np.array([np.sum(m * s.a["vx"]), np.sum(m * s.a["vy"])])
    ke = []
    for _ in range(50):
        apply_pair_damping(s, s.n, BETA_DT)
        vx, vy = s.a["vx"], s.a["vy"]
        ke.append(0.5 * np.sum(m * ((vx - 3.0) ** 2 + (vy + 1.0) ** 2)))
    p1 = np.array([np.sum(m * s.a["vx"]), np.sum(m * s.a["vy"])])
    # pairwise equal and opposite impulses: momentum to round-off of the 50 x 256 updates
    np.testing.assert_allclose(p1, p0, rtol=1e-12)
    assert np.all(np.diff(ke) < 0)                        # kinetic energy only goes down
    # a lattice moving as a whole is not damped at all
    s.a["vx"][:] = 10.0
    s.a["vy"][:] = 0.0
    apply_pair_damping(s, s.n, BETA_DT)
    assert np.all(s.a["vx"] == 10.0) and np.all(s.a["vy"] == 0.0)


@pytest.mark.mpi
def test_pair_damped_run_is_bitwise_on_1_and_2_ranks(tmp_path):
    import sys

    from helpers import ROOT, run_cli
    sys.path.insert(0, os.path.join(ROOT, "tools"))
    from friction_compare import variant

    text = variant("all_mca", 1e-9, scene="short").replace("end = 1e-09", "steps = 600")
    text = text.replace('hardening = 2.0e9\n', 'hardening = 2.0e9\npair_damping = 2.0e11\n', 1)
    assert "pair_damping" in text
    job = tmp_path / "job.toml"
    job.write_text(text)
    states = []
    for n in (1, 2):
        dump = tmp_path / f"s{n}.npz"
        res = run_cli(["run", str(job), "--out", str(tmp_path / f"o{n}"), "--dump-state",
                       str(dump)], ranks=n, cwd=tmp_path)
        assert res.returncode == 0, res.stderr
        states.append(np.load(dump))
    for k in states[0].files:
        assert np.array_equal(states[0][k], states[1][k]), k


def test_pair_damping_above_the_stable_bound_is_refused(tmp_path):
    import sys

    from helpers import ROOT, run_cli
    sys.path.insert(0, os.path.join(ROOT, "tools"))
    from friction_compare import variant

    text = variant("all_mca", 1e-9, scene="short").replace("end = 1e-09", "steps = 10")
    text = text.replace('hardening = 2.0e9\n', 'hardening = 2.0e9\npair_damping = 1.0e13\n', 1)
    job = tmp_path / "job.toml"
    job.write_text(text)
    res = run_cli(["run", str(job), "--out", str(tmp_path / "o")], cwd=tmp_path)
    assert res.returncode == 2
    assert "materials[0].pair_damping = 1e+13" in res.stderr and "beta dt <= 0.5" in res.stderr
    assert res.stderr.count("\n") == 1
