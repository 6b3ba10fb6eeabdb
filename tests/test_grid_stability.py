"""Where the explicit grid scheme fails, and that it stops with a clear message there."""
import numpy as np
import pytest

from helpers import run_cli

from hpc_mca.config import parse_job
from hpc_mca.engine.progress import Progress
from hpc_mca.engine.simulation import Simulation, SimulationError
from hpc_mca.grid import layout as L
from hpc_mca.parallel.comm import SerialWorld

BOX = """
[time]
steps = {steps}
courant = 0.5
[domain]
periodic_x = true
[[materials]]
name = "steel"
density = 7800.0
young = 210e9
poisson = {nu}
[[blocks]]
kind = "grid"
material = "steel"
x = [0.0, 0.032]
y = [0.0, 0.032]
cell = 0.001
"""


def _noise_run(courant, nu=0.3, steps=3000, seed=1, amplitude=1e-3):
    """Periodic-x box with free top/bottom, white-noise initial velocities (all modes)."""
    job = parse_job(BOX.format(steps=steps, nu=nu))
    sim = Simulation(job, SerialWorld())
    sim.courant = courant                 # bypass validation: we probe beyond the limit
    part = sim.grid.parts[0]
    rng = np.random.default_rng(seed)
    own = part.owned_node_slice()
    part.nodes[L.N_VX, own] = amplitude * rng.standard_normal(part.nodes[L.N_VX, own].shape)
    part.nodes[L.N_VY, own] = amplitude * rng.standard_normal(part.nodes[L.N_VY, own].shape)
    sim.grid.exchange_halos()
    return sim, sim.run(progress=Progress(1, enabled=False))


@pytest.mark.parametrize("nu", [0.2, 0.3, 0.4])
def test_courant_sweep_limit_is_h_over_cp(nu):
    # Bloch analysis of the one-point quad with lumped mass: omega_max = 2 c_p / h, so the
    # leapfrog limit is dt = h/c_p for every nu (docs/theory.md#grid-stable-time-step). White noise excites the
    # highest mode; 3000 steps let an unstable mode grow by >> 1e10 even 2 % past the limit.
    for c in (0.5, 0.9, 0.98):
        sim, stats = _noise_run(c, nu)
        assert stats["steps"] == 3000
    for c in (1.02, 1.1):
        with pytest.raises(SimulationError,
                           match="energy growth|inverted|non-finite|too distorted"):
            _noise_run(c, nu)


def test_blow_up_from_noise_below_the_roundoff_floor_is_caught():
    # The energy test ignores created energy below 1e6 x the energy of a round-off strain
    # (engine.runner.roundoff_energy: 7e-21 J/m here, floor 7e-15 J/m), so that round-off
    # motion of a run at rest is no "blow-up". Noise of 1e-12 m/s starts 1e9 below the
    # sweep's (energy ~4e-24 J/m, under the floor); an unstable run must still stop: at C =
    # 1.1 the highest mode grows by a factor ~1.5 per step (|g| of the leapfrog at
    # omega dt = 2.2), so it passes the floor within ~50 steps of the 3000.
    from hpc_mca.engine.runner import ENERGY_FLOOR_FACTOR, roundoff_energy
    floor = ENERGY_FLOOR_FACTOR * roundoff_energy(parse_job(BOX.format(steps=1, nu=0.3)))
    assert 1e-16 < floor < 1e-13            # the formula's value for this box (see above)
    with pytest.raises(SimulationError, match="energy growth|inverted|non-finite|too distorted"):
        _noise_run(1.1, amplitude=1e-12)
    _, stats = _noise_run(0.9, amplitude=1e-12, steps=500)   # stable: runs to its end
    assert stats["steps"] == 500


def test_default_courant_has_margin():
    # the default (0.5) and the validation limit (1.0): the job file cannot ask for more
    from hpc_mca.config import COURANT_LIMIT_GRID, JobError
    assert COURANT_LIMIT_GRID == 1.0
    with pytest.raises(JobError, match="courant"):
        parse_job(BOX.format(steps=10, nu=0.3).replace("courant = 0.5", "courant = 1.05"))


TANGLE = """
[time]
steps = 400
courant = 0.5
[[materials]]
name = "soft"
density = 1000.0
young = 1e9
poisson = 0.3
[[blocks]]
kind = "grid"
material = "soft"
x = [0.0, 0.02]
y = [0.0, 0.02]
cell = 0.001
[[boundaries]]
side = "bottom"
type = "fixed"
[[boundaries]]
side = "top"
type = "velocity"
range = [0.009, 0.011]
vy = -2000.0
"""


def test_inverted_zone_stops_the_run_naming_zone_and_step(tmp_path):
    # a punch at 2000 m/s (>> c_p = 1160 m/s) into a soft block tangles the zones under it
    job = tmp_path / "tangle.toml"
    job.write_text(TANGLE)
    res = run_cli(["run", str(job), "--out", str(tmp_path / "out")], cwd=tmp_path)
    assert res.returncode == 3, res.stderr
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in res.stderr
    msg = lines[0]
    assert msg.startswith("error: simulation stopped:")
    assert "inverted" in msg and "zone (i=" in msg and "at step" in msg


@pytest.mark.mpi
@pytest.mark.slow
def test_friction_job_failing_on_two_ranks_stops_with_the_failures_message(tmp_path):
    # the default friction job with a punch ramped to 30 km/s (5 c_p of steel) into the upper
    # body: its zones tangle after tens of steps, inside a compiled several-rank block that
    # has taken friction samples; the run must stop with the grid's message (exit 3), not a
    # traceback of the sample hand-over
    from hpc_mca.cli.main import default_job_path

    text = open(default_job_path()).read()
    traction = '[[boundaries]]\nside = "top"\ntype = "traction"\n'
    assert traction in text
    text = text.replace(traction, '[[boundaries]]\nside = "top"\ntype = "velocity"\n'
                        'range = [4.0e-8, 6.0e-8]\n'
                        'vy = { type = "ramp", value = -30000.0, rise = 5.0e-12 }\n\n' +
                        traction + 'range = [6.5e-8, 1.0e-7]\n', 1)
    job = tmp_path / "punch.toml"
    job.write_text(text)
    res = run_cli(["run", str(job), "--out", str(tmp_path / "out")], ranks=2, cwd=tmp_path)
    assert res.returncode == 3, res.stderr[-2000:]
    assert "Traceback" not in res.stderr
    errors = [ln for ln in res.stderr.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1 and errors[0].startswith("error: simulation stopped:")
    assert "at step" in errors[0]
    step = int(errors[0].split("at step ")[1].split()[0])
    assert step > 2                # samples (every 2nd step) were taken before the failure


def test_energy_check_is_the_documented_test():
    # engine.stages.energy_check, which the compiled blocks and the step-by-step path both
    # call: the first check fixes the energy present at the start; energy created beyond 10 %
    # of the scale (largest |total|, |work| seen, at least the round-off floor) is a blow-up,
    # less is not; a non-finite total always is; there is no growth test at the first step.
    from hpc_mca.engine import stages as S

    clk = np.zeros(S.C_N)
    clk[S.C_E0] = np.nan
    clk[S.C_E_FLOOR] = 1e-12
    clk[S.C_E_LIMIT] = 0.1
    clk[S.C_STEP] = 51.0
    assert S.energy_check(clk, 2.0, 1.0, 0.5, True) == S.E_OK
    assert clk[S.C_E0] == 2.5 and clk[S.C_E_MAX] == 3.0 and clk[S.C_W_MAX] == 0.5
    # created = total - work - e0 = 3.4 - 0.6 - 2.5 = 0.3, scale 3.4: 8.8 % (no blow-up)
    assert S.energy_check(clk, 2.4, 1.0, 0.6, True) == S.E_OK
    # created = 4.0 - 0.6 - 2.5 = 0.9 > 0.1 x 4.0: a blow-up, unless it is not a test
    assert S.energy_check(clk.copy(), 3.0, 1.0, 0.6, True) == S.E_GROWTH
    assert S.energy_check(clk.copy(), 3.0, 1.0, 0.6, False) == S.E_OK
    first = clk.copy()
    first[S.C_STEP] = 1.0
    assert S.energy_check(first, 3.0, 1.0, 0.6, True) == S.E_OK
    assert S.energy_check(clk.copy(), np.nan, 1.0, 0.6, True) == S.E_NONFINITE
    assert S.energy_check(clk.copy(), np.inf, 1.0, 0.6, False) == S.E_NONFINITE
    # below the floor nothing is a blow-up: the same relative growth on 1e-20 J/m
    tiny = np.zeros(S.C_N)
    tiny[S.C_E0] = np.nan
    tiny[S.C_E_FLOOR] = 1e-12
    tiny[S.C_E_LIMIT] = 0.1
    tiny[S.C_STEP] = 51.0
    assert S.energy_check(tiny, 1e-20, 0.0, 0.0, True) == S.E_OK
    assert S.energy_check(tiny, 1e-18, 0.0, 0.0, True) == S.E_OK
