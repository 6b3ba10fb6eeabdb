"""Damping band next to a grid interface ([mca] interface_damping, coupling.band): the
relaxation law, which automata it reaches, and decomposition independence; and the seeded
initial velocity noise ([mca] velocity_noise, seed) that makes independent realisations."""
import os
import sys

import numpy as np
import pytest

from helpers import ROOT, run_cli

from hpc_mca.config import parse_job
from hpc_mca.coupling.band import band_table, damp_band_kernel
from hpc_mca.scenes.build import mca_global_system

sys.path.insert(0, os.path.join(ROOT, "tools"))
import friction_compare as fc  # noqa: E402

D = fc.D
RATE = 4e12


def _job_text(steps=None, band=2 * D, seed=None):
    text = fc.variant("hybrid_N3", 1e-9, "short", 0.0, (0.45, 4e10), 2e11, rules="brittle",
                      interface_damping=(RATE, band), seed=seed)
    if steps:
        text = text.replace("end = 1e-09", f"steps = {steps}")
    return text


def test_relaxation_is_the_implicit_law_and_spares_rigid_motion():
    # automaton 0 moves relative to its foot 2, automaton 1 moves with its foot 3
    x = np.zeros(4)
    y = np.zeros(4)
    vx = np.array([3.0, 5.0, 1.0, 5.0])
    vy = np.array([-2.0, 0.5, 0.0, 0.5])
    mass = np.full(4, 2.0)
    prescribed = np.zeros((4, 2), dtype=np.int8)
    idx, foot = np.array([0, 1]), np.array([2, 3])
    alpha, dt, n = np.full(2, 1e12), 1e-13, 25
    total = 0.0
    for _ in range(n):
        v_old = (vx[idx].copy(), vy[idx].copy())
        total += damp_band_kernel(idx, foot, alpha, x, y, vx, vy, *v_old, mass, prescribed,
                                  dt)
    # v - v_foot decays by 1/(1 + alpha dt) per step exactly (round-off only)
    decay = (1.0 + alpha[0] * dt) ** -n
    assert vx[0] - 1.0 == pytest.approx(2.0 * decay, rel=1e-12)
    assert vy[0] == pytest.approx(-2.0 * decay, rel=1e-12)
    # motion with the foot (what the grid carries) is untouched, bit for bit
    assert (vx[1], vy[1]) == (5.0, 0.5) and x[1] == 0.0 and y[1] == 0.0
    # the band's work is the kinetic energy it took out (constant foot velocity: the
    # impulse x mid-step velocity bookkeeping is exact for this linear decay)
    ke = lambda u, w: 0.5 * 2.0 * (u * u + w * w)                       # noqa: E731
    assert total == pytest.approx(ke(vx[0], vy[0]) - ke(3.0, -2.0), rel=1e-12)
    # a prescribed component is left to its boundary
    prescribed[0, 0] = 1
    before = vx[0]
    damp_band_kernel(idx, foot, alpha, x, y, vx, vy, vx[idx].copy(), vy[idx].copy(), mass,
                     prescribed, dt)
    assert vx[0] == before and vy[0] != pytest.approx(-2.0 * decay, rel=1e-6)


def test_band_reaches_the_rows_within_its_thickness_with_the_quadratic_taper():
    job = parse_job(_job_text(), source="band.toml")
    system, cpl = mca_global_system(job)
    a = system.a
    band = 2 * D
    t = band_table(a, band, RATE)
    gid = t["gid"]
    foot = t["foot"]
    assert np.all(a["coupled"][foot] != 0) and np.all(a["coupled"][gid] == 0)
    # the foot is straight below or above (horizontal interfaces), one row away: with
    # band = 2d only the first free row on each side of the layer is reached (s = d)
    assert np.allclose(a["x"][gid], a["x"][foot], rtol=0, atol=1e-6 * D)
    s = np.abs(a["y"][gid] - a["y"][foot])
    assert np.allclose(s, D, rtol=1e-9)
    assert np.allclose(t["alpha"], RATE * (1.0 - s / band) ** 2, rtol=1e-12)
    n_columns = int(round(fc.SCENES["short"][0] / D))
    assert len(gid) == 2 * n_columns                     # two faces, one row each
    # a thicker band reaches the next row with the smaller weight (1 - 2d/3d)^2 = 1/9
    t3 = band_table(a, 3 * D, RATE)
    s3 = np.abs(a["y"][t3["gid"]] - a["y"][t3["foot"]])
    assert len(t3["gid"]) == 4 * n_columns
    assert np.allclose(np.sort(np.unique(np.round(t3["alpha"] / RATE, 9))), [1 / 9, 4 / 9])
    assert s3.max() == pytest.approx(2 * D, rel=1e-9)


def test_velocity_noise_is_seeded_momentum_free_and_spares_coupled_automata():
    systems = {}
    for seed in (1, 1, 2):
        job = parse_job(_job_text(seed=seed), source="noise.toml")
        systems.setdefault(seed, []).append(mca_global_system(job)[0].a)
    quiet = mca_global_system(parse_job(_job_text(), source="quiet.toml"))[0].a
    a, again, other = systems[1][0], systems[1][1], systems[2][0]
    assert np.array_equal(a["vx"], again["vx"]) and np.array_equal(a["vy"], again["vy"])
    assert not np.array_equal(a["vx"], other["vx"])
    free = a["coupled"] == 0
    assert np.all(a["vx"][~free] == quiet["vx"][~free])            # driven by their nodes
    m = a["mass"][free]
    for k in ("vx", "vy"):
        v = a[k][free] - quiet[k][free]
        # the mass-weighted mean is removed: no momentum beyond round-off (|v| ~ 1e-3 m/s)
        assert abs(np.sum(m * v)) <= 1e-12 * np.sum(m) * fc.NOISE
        # the sample standard deviation of n normal draws is sigma within 1/sqrt(2n) (one
        # standard error; n = the free automata, a few hundred); 4 standard errors allowed
        assert np.std(v) == pytest.approx(fc.NOISE, rel=4 / np.sqrt(2 * free.sum()))


@pytest.mark.mpi
def test_band_run_is_bitwise_the_same_on_1_and_2_ranks(tmp_path):
    # with the seeded velocity noise as well: the field is drawn in gid order on every rank
    job = tmp_path / "band.toml"
    job.write_text(_job_text(steps=400, seed=7))
    states = []
    for ranks in (1, 2):
        dump = tmp_path / f"state{ranks}.npz"
        res = run_cli(["run", str(job), "--out", str(tmp_path / f"o{ranks}"), "--dump-state",
                       str(dump)], ranks=ranks, cwd=tmp_path)
        assert res.returncode == 0, res.stdout + res.stderr
        states.append(np.load(dump))
    a, b = states
    assert a.files == b.files
    for k in a.files:
        assert np.array_equal(a[k], b[k]), k
