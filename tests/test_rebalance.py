"""Re-cutting the automata strips when their load drifts: the cut evens out the estimated
cost, migration stays neighbour-only, and a run that re-cuts is bitwise the run on one rank."""
import json

import numpy as np
import pytest

from helpers import run_cli

# an automata block (40 x 10 automata) carried along x at 100 m/s by its driven ends: by the
# end it has moved 1.2 cm = 0.3 of its length, so on two ranks the first strip empties into
# the second and the estimated cost of the busiest rank grows from 1.0 to ~1.3 of the mean
DRIFT = """
[job]
name = "drift"

[time]
end = 1.2e-4
courant = 0.5

[[materials]]
name = "steel"
density = 7800.0
young = 210e9
poisson = 0.25

[[blocks]]
name = "block"
kind = "mca"
material = "steel"
packing = "square"
x = [0.0, 0.04]
y = [0.0, 0.01]
cell = 0.001

[mca]
contacts = false
rebalance = REBALANCE

[[boundaries]]
side = "left"
type = "velocity"
vx = { type = "ramp", value = 100.0, rise = 2.0e-5 }

[[boundaries]]
side = "right"
type = "velocity"
vx = { type = "ramp", value = 100.0, rise = 2.0e-5 }

[[sensors]]
name = "mid"
x = 0.02
y = 0.005
"""


def _estimated(edges, lo, width, free, fixed):
    from hpc_mca.engine.rebalance import _estimated_imbalance
    return _estimated_imbalance(edges, lo, width, free, fixed)


def test_recut_evens_out_the_estimate_and_moves_automata_to_neighbours_only():
    from hpc_mca.parallel.decomposition import recut_strip

    width = 0.01
    free = np.zeros(100)
    free[60:80] = 1.0                              # all the automata in [0.6, 0.8)
    edges = np.array([0.0, 0.5, 1.0])
    new = recut_strip(edges, edges, 0.0, width, free, np.zeros(2), 0.05)
    # half of the cost on each side of 0.7 (the histogram is uniform inside its bins)
    assert new[1] == pytest.approx(0.7, abs=1e-12)
    assert _estimated(new, 0.0, width, free, np.zeros(2)) == pytest.approx(1.0, abs=1e-12)
    # four ranks: an edge may move only between its neighbouring edges (an automaton changes
    # owner to a neighbouring rank at most), so one re-cut does not balance, a second one does
    edges = np.array([0.0, 0.25, 0.5, 0.75, 1.0])
    one = recut_strip(edges, edges, 0.0, width, free, np.zeros(4), 0.02)
    assert np.all(one[1:-1] >= edges[:-2]) and np.all(one[1:-1] <= edges[2:])
    before = _estimated(edges, 0.0, width, free, np.zeros(4))
    after1 = _estimated(one, 0.0, width, free, np.zeros(4))
    two = recut_strip(one, edges, 0.0, width, free, np.zeros(4), 0.02)
    after2 = _estimated(two, 0.0, width, free, np.zeros(4))
    # 15 of the 20 bins in [0.5, 0.75), 5 in [0.75, 1): the busiest holds 3x the mean
    assert before == pytest.approx(3.0) and after1 < before and after2 < after1
    # a rank's fixed cost (its grid zones) counts: it gets fewer automata
    new = recut_strip(np.array([0.0, 0.5, 1.0]), np.array([0.0, 0.5, 1.0]), 0.0, width,
                      np.full(100, 1.0), np.array([50.0, 0.0]), 0.05)
    assert new[1] == pytest.approx(0.25, abs=1e-12)          # 50 + 25 = 75 = 0 + 75
    # strips never narrower than the ghost layer; no admissible cut -> None
    new = recut_strip(np.array([0.0, 0.5, 1.0]), np.array([0.0, 0.5, 1.0]), 0.0, width,
                      free, np.zeros(2), 0.45)
    assert np.diff(new).min() >= 0.45 - 1e-12
    assert recut_strip(np.array([0.0, 0.5, 1.0]), np.array([0.0, 0.5, 1.0]), 0.0, width,
                       free, np.zeros(2), 0.6) is None
    # coupled automata stay in their grid strip: the edge drifts at most as far from the
    # grid edge as the ghost layer allows (width >= min_width + 2 drift)
    new = recut_strip(np.array([0.0, 0.5, 1.0]), np.array([0.0, 0.5, 1.0]), 0.0, width,
                      free, np.zeros(2), 0.3, coupled=True)
    drift = abs(new[1] - 0.5)
    assert 0.0 < drift and np.diff(new).min() >= 0.3 + 2 * drift - 1e-9


def test_rebalance_key_is_checked():
    from hpc_mca.config import JobError, parse_job

    with pytest.raises(JobError, match=r"mca.rebalance = 1.0: must be 0"):
        parse_job(DRIFT.replace("REBALANCE", "1.0"))
    assert parse_job(DRIFT.replace("REBALANCE", "0")).mca.rebalance == 0.0
    assert parse_job(DRIFT.replace("rebalance = REBALANCE\n", "")).mca.rebalance == 1.25


@pytest.mark.mpi
def test_drifting_block_is_recut_and_stays_bitwise(tmp_path):
    dumps, summaries = {}, {}
    for name, ranks, threshold in (("one", 1, "1.25"), ("off", 2, "0"), ("on", 2, "1.25")):
        job = tmp_path / f"{name}.toml"
        job.write_text(DRIFT.replace("REBALANCE", threshold))
        res = run_cli(["run", str(job), "--out", str(tmp_path / name), "--dump-state",
                       str(tmp_path / f"{name}.npz")], ranks=ranks, cwd=tmp_path)
        assert res.returncode == 0, res.stderr[-2000:]
        dumps[name] = np.load(tmp_path / f"{name}.npz")
        summaries[name] = json.loads((tmp_path / name / "summary.json").read_text())
    # the run is the same arithmetic on any decomposition, re-cut or not
    for name in ("off", "on"):
        for k in dumps["one"].files:
            assert np.array_equal(dumps["one"][k], dumps[name][k], equal_nan=True), (name, k)
    # without re-cuts the estimated imbalance grows past the threshold (the block leaves the
    # first strip: 0.3 of its automata change rank); with them it is cut back below it
    off = summaries["off"]["load_balance"]
    on = summaries["on"]["load_balance"]
    assert off["recuts"] == [] and max(r[2] for r in off["imbalance"]) > 1.25
    assert len(on["recuts"]) >= 1
    for step, before, after in on["recuts"]:
        assert before > 1.25 and after < 1.05, (step, before, after)
    # between the checks the drift adds at most ~0.1 of imbalance (200 steps move the block
    # ~1.2 mm = 3 % of it) before the next re-cut
    assert max(r[2] for r in on["imbalance"]) < 1.4
