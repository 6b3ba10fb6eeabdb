"""Column hand-over between strips: no thrash for a column vibrating about a strip edge, and a
hand-over moves columns without building anything from the reference state again."""
import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from helpers import MPI_TIMEOUT, ROOT, mpiexec, run_cli

pytestmark = pytest.mark.mpi

H = 1e-3                 # zone size, m
PERIOD = 100e-6          # s
PERIODS = 2.5

# A periodic block shaken along x by its top and bottom rows: every column's displacement is
# u(t) = A (1 - cos 2 pi t / T), between 0 and 2A = 0.8 zones. On 2 ranks the strip edges lie
# half a zone from the column centres next to them, so the columns left of each edge cross
# it and come back, by at most 0.3 zone (less than the hand-over hysteresis, 0.5 zone).
SHAKE = """
[time]
end = {end}
courant = 0.5
[domain]
periodic_x = true
[[materials]]
name = "steel"
density = 7800.0
young = 210e9
poisson = 0.3
[[blocks]]
kind = "grid"
material = "steel"
x = [0.0, 0.016]
y = [0.0, 0.004]
cell = 0.001
[grid]
viscosity_quadratic = 2.0
viscosity_linear = 0.1
hourglass = 0.05
[[boundaries]]
side = "bottom"
type = "velocity"
vx = {{ type = "table", t = {t}, value = {v} }}
vy = 0.0
[[boundaries]]
side = "top"
type = "velocity"
vx = {{ type = "table", t = {t}, value = {v} }}
vy = 0.0
"""


def shake_job(amplitude=0.4 * H):
    """The shaking job: velocity A w sin(w t) as a table of 32 points per period."""
    t = np.linspace(0.0, PERIODS * PERIOD, int(32 * PERIODS) + 1)
    w = 2 * math.pi / PERIOD
    v = amplitude * w * np.sin(w * t)
    fmt = lambda a: "[" + ", ".join(f"{x:.9g}" for x in a) + "]"   # noqa: E731
    return SHAKE.format(end=PERIODS * PERIOD, t=fmt(t), v=fmt(v))


def table_displacement(text):
    """Largest displacement the table velocity gives (exact integral of the piecewise-linear
    history), m."""
    import tomllib
    vx = tomllib.loads(text)["boundaries"][0]["vx"]
    t, v = np.array(vx["t"]), np.array(vx["value"])
    u = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))])
    return u.max()


def probe(job_path, ranks, hysteresis=None, check_flag=False):
    """tests/handover_probe.py under mpiexec: its JSON record (check_flag: on the staged
    path, with the hand-over flag checked against the exact decision)."""
    cmd = [mpiexec(), "-n", str(ranks), sys.executable, f"{ROOT}/tests/handover_probe.py",
           str(job_path)]
    if hysteresis is not None:
        cmd += ["--hysteresis", str(hysteresis)]
    env = None
    if check_flag:
        cmd += ["--check-flag"]
        env = dict(os.environ, HPC_MCA_STAGED="1")
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=MPI_TIMEOUT, env=env)
    assert res.returncode == 0, res.stdout + res.stderr
    return json.loads(res.stdout.strip().splitlines()[-1])


def test_a_column_vibrating_about_a_strip_edge_is_not_handed_over(tmp_path):
    text = shake_job()
    # the motion really crosses the edges (0.5 zone away) but not edge + hysteresis (1 zone);
    # 0.8 zone expected, the margin 0.05 zone covers the table's sampling of the sine
    u_max = table_displacement(text)
    assert 0.75 * H < u_max < 0.85 * H, u_max
    job = tmp_path / "shake.toml"
    job.write_text(text)
    out = tmp_path / "out"
    res = run_cli(["run", str(job), "--out", str(out)], ranks=2, cwd=tmp_path)
    assert res.returncode == 0, res.stdout + res.stderr
    stats = json.loads((out / "summary.json").read_text())
    assert stats["steps"] > 40 * 20, stats            # many hand-over checks (every 20 steps)
    assert stats["columns_handed_over"] == 0, stats
    # the control: without the hysteresis the same motion hands the edge columns back and
    # forth (so the test above would see a thrashing hand-over)
    r = probe(job, 2, hysteresis=0.0)
    assert r["stats"]["columns_handed_over"] >= 4, r
    assert r["handovers"] >= 4, r


SLIDE = """
# a periodic block pushed along x at 60 m/s by its top and bottom rows: its columns slide
# across both strip edges of a 2-rank run
[time]
steps = 1500
courant = 0.5
[domain]
periodic_x = true
[[materials]]
name = "steel"
density = 7800.0
young = 210e9
poisson = 0.3
[[blocks]]
kind = "grid"
material = "steel"
x = [0.0, 0.02]
y = [0.0, 0.006]
cell = 0.001
[grid]
viscosity_quadratic = 2.0
viscosity_linear = 0.1
hourglass = 0.05
[[boundaries]]
side = "bottom"
type = "velocity"
vx = { type = "ramp", value = 60.0, rise = 2e-5 }
vy = 0.0
[[boundaries]]
side = "top"
type = "velocity"
vx = { type = "ramp", value = 60.0, rise = 2e-5 }
vy = 0.0
"""


def test_handover_moves_columns_without_rebuilding_from_the_reference_state(tmp_path):
    job = tmp_path / "slide.toml"
    job.write_text(SLIDE)
    r = probe(job, 2)
    moved, handovers = r["stats"]["columns_handed_over"], r["handovers"]
    # the rows slide by u = v (t - rise/2) (the ramp's integral); the columns follow within a
    # fraction of a zone, and a column is handed over once its centre is half a zone beyond
    # an edge that lies half a zone from it: floor(u / h) columns cross each of the 2 edges,
    # one less if the interior lags the driven rows by enough to miss the last one
    u = 60.0 * (r["stats"]["time"] - 0.5 * 2e-5)
    per_edge = math.floor(u / H)
    assert per_edge >= 5, u
    assert 2 * (per_edge - 1) <= moved <= 2 * per_edge, (moved, u)
    assert handovers >= per_edge, r
    # nothing of the set-up runs again during the run: no assembly, no reference state, no
    # node masses or start-up corner forces (masses and forces travel with their columns)
    assert all(n == 0 for n in r["setup_calls"].values()), r["setup_calls"]


def test_the_handover_flag_never_misses_a_moving_column(tmp_path):
    """The step's hand-over flag (engine.stages.columns_may_move) lets the several-rank
    block skip the Python hand-over where no column can move: it must be True at every
    check where the exact decision moves a column (else a column would be handed over
    late), and False at some (else it saves nothing)."""
    job = tmp_path / "slide.toml"
    job.write_text(SLIDE)
    f = probe(job, 2, check_flag=True)["flag"]
    assert f["checks"] >= 2 * (1500 // 20), f          # both ranks, every 20 steps
    assert f["moving"] > 0, f
    assert f["missed"] == 0, f
    assert f["flagged"] < f["checks"], f
