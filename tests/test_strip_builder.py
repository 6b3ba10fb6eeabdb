"""The per-strip automata builder (hpc_mca/scenes/strip_automata.py) against the global one
(hpc_mca/scenes/build.py mca_global_system, kept as the oracle).

Every comparison is exact (np.array_equal): the strip builder promises the same gids and the
same floating-point operations per automaton and pair, so a run started from it is bitwise
the run started from the global system. Covered: square, hex_x and hex_y blocks, free and
coupled (N = 1, 2, 3, horizontal and vertical faces, periodic x), contact surfaces, velocity
noise, the interface band, boundary tables, sensors, and the strip edges of the
decomposition on 1, 2, 3 and 5 ranks.
"""
import os
import sys

import numpy as np
import pytest

from helpers import ROOT

sys.path.insert(0, os.path.join(ROOT, "tools"))
from bench_scale import job_text  # noqa: E402
from interface_jobs import plane_wave_job  # noqa: E402

from hpc_mca.config import parse_job  # noqa: E402
from hpc_mca.scenes import strip_automata as SA  # noqa: E402
from hpc_mca.scenes.assemble import AUTOMATON_COST, ZONE_COST  # noqa: E402
from hpc_mca.scenes.build import column_costs, grid_parts, mca_global_system  # noqa: E402

JOBS = os.path.join(ROOT, "jobs")


def _read(name):
    with open(os.path.join(JOBS, name)) as f:
        return f.read()


def _noisy(text):
    """A friction job with velocity noise and an interface band (the global-sum cases)."""
    return text + ("\n[mca]\ninterface_damping = 4.0e12\ninterface_band = 5e-9\n"
                   "velocity_noise = 0.001\nseed = 3\n")


def _plain(packing, periodic):
    """One free mca block of ``packing`` (no grid): the make_packing lattice with its masks
    (hex rows / columns that stick out lose their last automaton)."""
    return (f"[job]\nname = \"plain\"\n[time]\nsteps = 1\ncourant = 0.5\n[domain]\nperiodic_x = "
            f"{'true' if periodic else 'false'}\n[[materials]]\nname = \"steel\"\n"
            "density = 7800.0\nyoung = 210e9\npoisson = 0.3\n[[blocks]]\nkind = \"mca\"\n"
            f"packing = \"{packing}\"\nmaterial = \"steel\"\nx = [0.0, 0.024]\n"
            "y = [0.0, 0.011]\ncell = 1e-3\n")


CASES = {
    "friction (square, coupled above and below, contact)": _read("friction.toml"),
    "friction, noise and band": _noisy(_read("friction.toml")),
    "lamb_hybrid (square, vertical and horizontal faces)": _read("lamb_hybrid.toml"),
    "lamb_hybrid_hex (hex_x)": _read("lamb_hybrid_hex.toml"),
    "bench_scale (periodic square, coupled)": job_text(3000, 3000),
    "plain square": _plain("square", False),
    "plain hex_x": _plain("hex_x", False),
    "plain hex_y": _plain("hex_y", False),
    "plain hex_x periodic": _plain("hex_x", True),
}
for _n in (1, 2, 3):
    CASES[f"hex_x above, periodic, N={_n}"] = plane_wave_job(
        n_sub=_n, length=12, width=4, packing="hex_x", axis="y", kinds=("grid", "mca"))
    CASES[f"hex_y left, N={_n}"] = plane_wave_job(
        n_sub=_n, length=12, width=4, packing="hex_y", axis="x", kinds=("mca", "grid"))
    CASES[f"square right, N={_n}"] = plane_wave_job(
        n_sub=_n, length=12, width=4, packing="square", axis="x", kinds=("grid", "mca"))


def _build(text):
    job = parse_job(text)
    geoms = grid_parts(job)
    system, table = mca_global_system(job, geoms)
    return job, geoms, system, table, SA.block_indices(job, geoms)


def _pairs_by_key(p):
    order = np.lexsort((p["gid_j"], p["gid_i"]))
    return {k: v[order] for k, v in p.items() if k not in ("i", "j")}


def _assert_same(ref_a, ref_p, a, p, what):
    """``a``/``p`` equal the rows of the global ``ref_a``/``ref_p`` with their gids/keys."""
    rows = np.searchsorted(ref_a["gid"], a["gid"])
    assert np.array_equal(ref_a["gid"][rows], a["gid"]), what
    for k in ref_a:
        assert np.array_equal(ref_a[k][rows], a[k]), f"{what}: automaton field {k}"
    rp, lp = _pairs_by_key(ref_p), _pairs_by_key(p)
    key_r = rp["gid_i"] * (1 << 32) + rp["gid_j"]
    key_l = lp["gid_i"] * (1 << 32) + lp["gid_j"]
    rows = np.searchsorted(key_r, key_l)
    assert np.array_equal(key_r[np.minimum(rows, len(key_r) - 1)], key_l), \
        f"{what}: a pair the global builder does not have"
    for k in rp:
        assert np.array_equal(rp[k][rows], lp[k]), f"{what}: pair field {k}"
    return rows


def _decomp(job, geoms, specs, ranks, rank):
    from hpc_mca.parallel.decomposition import Decomposition
    cx, cost = column_costs(geoms, zone_cost=ZONE_COST)
    gx, gn = SA.strip_costs(specs)
    strip = SA.strip_bounds_grouped(job.bounds[0], job.bounds[1], cx, cost, gx, gn,
                                    AUTOMATON_COST, ranks, job.periodic_x)
    return Decomposition(job.bounds, job.periodic_x, strip, rank, ranks)


@pytest.mark.parametrize("case", list(CASES))
def test_whole_job_selection_is_the_global_system(case):
    job, geoms, system, table, specs = _build(CASES[case])
    assert SA.total_automata(specs) == system.n
    picks = [s.columns(np.arange(s.nk)) for s in specs]
    sel = SA.Selection(job, geoms, specs, picks, pairs=True)
    a = sel.system.a
    if job.mca.velocity_noise > 0:
        SA.add_velocity_noise_local(job, geoms, specs, a,
                                    len(table["gid"]) if table is not None else 0,
                                    job.mca.velocity_noise, job.mca.seed)
    assert np.array_equal(a["gid"], system.a["gid"])
    rows = _assert_same(system.a, system.p, a, sel.system.p, case)
    assert len(rows) == system.npairs
    if table is not None:
        cpl = SA.coupled_selection(job, geoms, specs)
        for k in table:
            assert np.array_equal(cpl.table[k], table[k]), f"coupling table {k}"
        ca = cpl.system.a
        got = ca["mass"][np.searchsorted(ca["gid"], table["gid"])]
        assert np.array_equal(got, system.a["mass"][table["gid"]])


@pytest.mark.parametrize("ranks", [2, 3, 5])
@pytest.mark.parametrize("case", list(CASES))
def test_strips_hold_the_global_automata_and_pairs(case, ranks):
    # every rank's strip is the global system's rows (fields, pairs, noise) for its gids;
    # the strips together hold every automaton that some rank owns and every pair of one
    job, geoms, system, table, specs = _build(CASES[case])
    h_max = max([g.h for g in geoms] + [0.0])
    d_max = max(s.d for s in specs)
    margin = h_max + 2.0 * d_max + job.mca.skin * min(s.d for s in specs)
    owned = np.zeros(system.n, bool)
    for r in range(ranks):
        decomp = _decomp(job, geoms, specs, ranks, r)
        sel = SA.build_strip(job, geoms, specs, decomp, r, margin)
        a, p = sel.system.a, sel.system.p
        if job.mca.velocity_noise > 0:
            SA.add_velocity_noise_local(job, geoms, specs, a, len(table["gid"]),
                                        job.mca.velocity_noise, job.mca.seed)
        _assert_same(system.a, system.p, a, p, f"{case}, rank {r} of {ranks}")
        if table is not None and len(table["gid"]):
            decomp.set_coupled(table["gid"], table["part"], table["lc"], geoms)
        mine = decomp.automaton_owner(system.a["x"], system.a["gid"]) == r
        assert np.isin(system.a["gid"][mine], a["gid"]).all(), "an owned automaton missing"
        # every global pair with an owned member is in the strip
        gi, gj = system.p["gid_i"], system.p["gid_j"]
        need = mine[gi] | mine[gj]
        key = _pairs_by_key(p)
        have = set(zip(key["gid_i"].tolist(), key["gid_j"].tolist()))
        assert all((int(i), int(j)) in have for i, j in zip(gi[need], gj[need]))
        owned |= mine
    assert owned.all()


@pytest.mark.parametrize("ranks", [1, 2, 3, 5])
@pytest.mark.parametrize("case", list(CASES))
def test_strip_edges_are_the_global_builders(case, ranks):
    # the cut computed from the per-column counts is the cut of every automaton's x
    from hpc_mca.parallel.decomposition import strip_bounds
    job, geoms, system, _, specs = _build(CASES[case])
    cx, cost = column_costs(geoms, zone_cost=ZONE_COST)
    ref = strip_bounds(job.bounds[0], job.bounds[1], np.concatenate([cx, system.a["x"]]),
                       np.concatenate([cost, np.full(system.n, AUTOMATON_COST)]), ranks,
                       job.periodic_x)
    got = _decomp(job, geoms, specs, ranks, 0).strip
    assert np.array_equal(got, ref)


def test_grouped_cut_on_random_items():
    # many equal costs in groups (rounding of the running sums), items and groups mixed,
    # ties of x between an item and a group (the item comes first, as in the stable sort)
    from hpc_mca.parallel.decomposition import strip_bounds
    rng = np.random.default_rng(7)
    for trial in range(20):
        ix = rng.integers(0, 50, size=30) * 0.1
        ic = rng.uniform(0.5, 2.0, size=30) * 1e-7
        gx = rng.integers(0, 60, size=40) * 0.05
        gn = rng.integers(1, 400, size=40)
        c = 1.0 / 3.0e6
        for periodic in (False, True):
            for n in (2, 3, 7):
                ref = strip_bounds(-0.1, 6.0, np.concatenate([ix, np.repeat(gx, gn)]),
                                   np.concatenate([ic, np.full(gn.sum(), c)]), n, periodic)
                got = SA.strip_bounds_grouped(-0.1, 6.0, ix, ic, gx, gn, c, n, periodic)
                assert np.array_equal(got, ref), (trial, periodic, n)


@pytest.mark.parametrize("n", [1, 7, 8, 129, 4096, 4097, 8193, 100_003, 1_000_001])
def test_streamed_sum_is_numpys(n):
    # the noise's mean is np.sum over the free automata: the streamed pairwise sum must be
    # that sum bit for bit, whatever the chunks
    rng = np.random.default_rng(n)
    v = rng.normal(size=(3, n)) * rng.uniform(0.0, 1e6, size=(1, n))
    cuts = np.sort(rng.integers(0, n, size=5))
    chunks = np.split(v, cuts, axis=1)
    got = SA._pairwise_sum(SA._Stream(iter(chunks), 3), n)
    assert [float(g) for g in got] == [float(np.sum(row)) for row in v]


@pytest.mark.parametrize("case", ["friction (square, coupled above and below, contact)",
                                  "friction, noise and band"])
def test_contact_bodies_band_and_boundaries(case):
    from hpc_mca.coupling.band import band_table
    from hpc_mca.mca.boundary import boundary_table
    job, geoms, system, table, specs = _build(CASES[case])
    bodies = SA.contact_bodies(specs)
    # from the gids, in any order (a strip's automata)
    order = np.random.default_rng(1).permutation(system.n)
    side, anchor = bodies.of(system.a["gid"][order])
    assert np.array_equal(side, system.contact_side[order])
    assert np.array_equal(anchor != 0, system.contact_anchor[order])
    x_lo, x_hi, y_lo, y_hi = job.bounds
    d_max = max(s.d for s in specs)
    sides = SA.near_lines(job, geoms, specs, [], [y_lo, y_hi], 2.0 * d_max).system.a
    ref_v, ref_t = boundary_table(job, system.a)
    got_v, got_t = boundary_table(job, sides)
    assert len(ref_v) == len(got_v) and len(ref_t) == len(got_t)
    for r, g in zip(ref_v + ref_t, got_v + got_t):
        assert np.array_equal(r[0], g[0]) and r[1] == g[1]
        if len(r) > 3:
            assert np.array_equal(r[3], g[3])
    thickness = 5e-9
    xl = [f.line for s in specs for f in s.faces if f.axis == "y"]
    yl = [f.line for s in specs for f in s.faces if f.axis == "x"]
    band = SA.near_lines(job, geoms, specs, xl, yl, thickness + d_max).system.a
    ref = band_table(system.a, thickness, 4e12)
    got = band_table(band, thickness, 4e12)
    assert len(ref["gid"]) > 0
    for k in ref:
        assert np.array_equal(ref[k], got[k]), k


def test_unresolved_contact_surface_has_the_global_message():
    # a tiny amplitude half-way between two rows: both builders refuse it alike
    from hpc_mca.scenes.build import SceneError
    text = _read("friction.toml")
    assert "y = 1.1e-7, amplitude = 1.0e-9" in text
    text = text.replace("y = 1.1e-7, amplitude = 1.0e-9", "y = 1.1125e-7, amplitude = 1e-12")
    job = parse_job(text)
    geoms = grid_parts(job)
    with pytest.raises(SceneError) as ref:
        mca_global_system(job, geoms)
    with pytest.raises(SceneError) as got:
        SA.contact_bodies(SA.block_indices(job, geoms))
    assert str(got.value) == str(ref.value)


class _GatherWorld:
    """Stands in for the communicator of one rank of ``size``: allgather returns the rows
    given (all ranks' contributions, collected beforehand)."""

    def __init__(self, rank, size, rows=None):
        self.rank, self.size, self.rows, self.sent = rank, size, rows, None

    def allgather(self, obj):
        self.sent = obj
        return self.rows if self.rows is not None else [obj]


@pytest.mark.parametrize("ranks", [1, 2, 3])
def test_sensor_automata_are_the_global_search(ranks):
    # each rank searches the automata of its strip; the nearest over the ranks (smaller
    # gid on a tie) is the automaton the search over the whole job in gid order finds
    from hpc_mca.engine.sensors import nearest_automata
    from hpc_mca.scenes.assemble import _nearest_automata
    b = parse_job(_read("friction.toml")).mca_blocks[0]
    # inside the automata layer: on an automaton, between two, at the seam of periodic x
    where = [(b.x0 + f * (b.x1 - b.x0), b.y0 + g * (b.y1 - b.y0))
             for f, g in ((0.31, 0.5), (0.62, 0.37), (0.001, 0.8), (0.999, 0.2))]
    text = _read("friction.toml") + "".join(
        f'\n[[sensors]]\nname = "s{k}"\nx = {x!r}\ny = {y!r}\n'
        for k, (x, y) in enumerate(where))
    job, geoms, system, _, specs = _build(text)
    ref = nearest_automata(job.sensors, geoms, system.a)
    assert len(ref) >= 4
    rows, worlds = [], []
    for r in range(ranks):
        decomp = _decomp(job, geoms, specs, ranks, r)
        sel = SA.build_strip(job, geoms, specs, decomp, r, 0.0)
        w = _GatherWorld(r, ranks)
        _nearest_automata(job, w, geoms, decomp, sel.system.a)
        rows.append(w.sent)
        worlds.append((decomp, sel))
    for r, (decomp, sel) in enumerate(worlds):
        got = _nearest_automata(job, _GatherWorld(r, ranks, rows), geoms, decomp,
                                sel.system.a)
        assert got == ref
