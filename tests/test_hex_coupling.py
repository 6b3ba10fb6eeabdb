"""Hexagonal packings at a grid interface: the node-centred hex lattice (hpc_mca/coupling/
lattice.py), its index rules, the orientations it admits and the vertical interface of hex_y
(its close-packed columns). The plane-wave checks of hex_x at horizontal interfaces are in
tests/test_coupling.py, Lamb's problem with a hex_y block in tests/test_lamb_hybrid.py."""
import math
import os
import sys

import numpy as np
import pytest
from scipy.interpolate import CubicSpline

from helpers import ROOT, read_sensors, run_cli, run_inprocess

sys.path.insert(0, os.path.join(ROOT, "tools"))
from interface_jobs import RHO, plane_wave_job, pulse  # noqa: E402
from test_coupling import reflection  # noqa: E402

H = 1e-3
SQ3 = math.sqrt(3.0)


def _system(text):
    from hpc_mca.config import parse_job
    from hpc_mca.scenes.build import grid_parts, mca_global_system

    job = parse_job(text)
    geoms = grid_parts(job)
    system, table = mca_global_system(job, geoms)
    return job, geoms, system, table


def _lattice_of(job, geoms):
    from hpc_mca.coupling.lattice import find_coupled_faces, node_lattice

    b = [b for b in job.blocks if b.kind == "mca"][0]
    return b, node_lattice(b, job.periodic_x, find_coupled_faces(b, geoms), job.mca.substeps)


CASES = {  # name: plane-wave job arguments (the mca half of each; length 12 zones)
    "hex_x above, periodic": dict(packing="hex_x", axis="y", kinds=("grid", "mca")),
    "hex_x below, periodic": dict(packing="hex_x", axis="y", kinds=("mca", "grid")),
    "hex_y right": dict(packing="hex_y", axis="x", kinds=("grid", "mca")),
    "hex_y left": dict(packing="hex_y", axis="x", kinds=("mca", "grid")),
}


@pytest.mark.parametrize("substeps", [1, 2])
@pytest.mark.parametrize("case", list(CASES))
@pytest.mark.parametrize("n_sub", [1, 2, 3])
def test_index_rules_give_the_built_lattice(case, n_sub, substeps):
    # the per-automaton rules (position of (i, j), neighbours, half factor, interface
    # weight) reproduce what the builder made from the whole block: positions in gid order,
    # the linked pairs (found there by distance), the scaled volumes, the coupled row
    # (its line shifted by d/2 off the nodes where it has ends and no sub-steps need an
    # automaton on every node: lattice.line_offset)
    from hpc_mca.coupling.lattice import (half_factor, interface_weight, lattice_indices,
                                          lattice_neighbours, lattice_position)

    job, geoms, system, table = _system(plane_wave_job(n_sub=n_sub, length=12, width=4,
                                                       substeps=substeps, **CASES[case]))
    block, lat = _lattice_of(job, geoms)
    a, p = system.a, system.p
    i, j = lattice_indices(lat)
    x, y = lattice_position(lat, i, j)
    assert len(x) == system.n
    assert np.array_equal(x, a["x"]) and np.array_equal(y, a["y"])
    index = {(int(u), int(v)): k for k, (u, v) in enumerate(zip(i, j))}
    rule = {tuple(sorted((index[(int(u), int(v))], index[nb])))
            for u, v in zip(i, j) for nb in lattice_neighbours(lat, int(u), int(v))}
    built = set(zip(p["i"].tolist(), p["j"].tolist()))
    assert rule == {tuple(sorted(q)) for q in built}
    full = 0.5 * SQ3 * lat.d ** 2
    assert np.allclose(a["vol"], full * half_factor(lat, x, y), rtol=1e-14)
    # coupled row: on the face, every N-th automaton on a node, xi = (i mod N)/N
    g = geoms[0]
    along = a["x"] if lat.kind == "hex_x" else a["y"]
    s0 = g.x0 if lat.kind == "hex_x" else g.y0
    c = a["coupled"] != 0
    left, xi = interface_weight(along[c], s0, g.h)
    periodic_row = lat.kind == "hex_x" and lat.periodic_x
    assert lat.offset == (0 if periodic_row or substeps > 1 else 1)
    want = (np.arange(n_sub) + 0.5 * lat.offset) / n_sub
    assert np.allclose(np.sort(np.unique(np.round(xi, 12))), want)
    assert np.allclose(np.sort(table["xi"]), np.sort(xi))


@pytest.mark.parametrize("substeps", [1, 2])
@pytest.mark.parametrize("case", list(CASES))
@pytest.mark.parametrize("n_sub", [1, 2, 3])
def test_coupled_row_isotropy_weights_and_node_mass(case, n_sub, substeps):
    # (1.1) sum_c w_c n_c n_c = I and W = 2 for every coupled half automaton inside the face;
    # at the ends of a face with ends: on the nodes (sub-steps) quarter automata whose two
    # pairs give an off-diagonal sum_c w n n (not isotropic), shifted off the nodes (no
    # sub-steps) half automata whose cells end on the free face, a free-surface automaton
    # like any other (diagonal, the free direction 2/3: no shear enters the volume). The
    # interpolation weights of each interior interface node sum to N (so a uniform traction
    # gives every node the same force), and the interface node mass is
    # rho h (h/2 + sqrt(3) d/4), half of each side's cell (docs/theory.md#interface-nodes-and-half-automata). Round-off bars.
    from hpc_mca.config import parse_job
    from hpc_mca.engine.simulation import Simulation
    from hpc_mca.grid import layout as L
    from hpc_mca.parallel.comm import SerialWorld

    text = plane_wave_job(n_sub=n_sub, length=12, width=6, substeps=substeps, **CASES[case])
    job, geoms, system, table = _system(text)
    a, p = system.a, system.p
    dx = a["x"][p["j"]] - a["x"][p["i"]]
    dy = a["y"][p["j"]] - a["y"][p["i"]]
    if system.box.px:
        dx -= system.box.arr[0] * np.round(dx / system.box.arr[0])
    r = np.hypot(dx, dy)
    nx, ny = dx / r, dy / r
    A = np.zeros((system.n, 3))
    W = np.zeros(system.n)
    for w, who in ((p["w_ij"], p["i"]), (p["w_ji"], p["j"])):
        for k, v in enumerate((nx * nx, ny * ny, nx * ny)):
            np.add.at(A[:, k], who, w * v)
        np.add.at(W, who, w)
    lat = _lattice_of(job, geoms)[1]
    if lat.kind == "hex_x":
        end = (np.abs(a["x"] - lat.x0) < lat.d) | (np.abs(a["x"] - lat.x1) < lat.d)
    else:
        end = (np.abs(a["y"] - lat.y0) < lat.d) | (np.abs(a["y"] - lat.y1) < lat.d)
    if lat.kind == "hex_x" and lat.periodic_x:
        end[:] = False
    cpl = a["coupled"] != 0
    c = cpl & ~end
    assert c.sum() >= 3
    assert np.abs(A[c] - [1.0, 1.0, 0.0]).max() < 1e-12
    assert np.abs(W[c] - 2.0).max() < 1e-12
    ends = cpl & end
    if ends.any():
        if lat.offset == 1:
            free = 1 if lat.kind == "hex_y" else 0          # yy across a vertical face
            assert np.abs(A[ends, 2]).max() < 1e-12
            assert np.abs(A[ends, 1 - free] - 1.0).max() < 1e-12
            assert np.abs(A[ends, free] - 2.0 / 3.0).max() < 1e-12
        else:
            assert np.abs(A[ends, 2]).min() > 0.5
    sim = Simulation(parse_job(text), SerialWorld())
    part = sim.grid.parts[0]
    d = H / n_sub
    want = RHO * H * (0.5 * H + 0.25 * SQ3 * d)
    sums = {}
    for li, row, w in zip(*_gather(sim)):
        sums[(li, row)] = sums.get((li, row), 0.0) + w
    interior = [k for k in sums if _interior(part, k, lat)]
    assert interior
    for k in interior:
        assert abs(sums[k] - n_sub) < 1e-12, (k, sums[k])
        assert abs(part.nodes[L.N_MASS, k[0], k[1]] / want - 1.0) < 1e-12


def _gather(sim):
    """(local column, row, weight) of every force-gather entry of the interface nodes."""
    cpl = sim.m.coupling.bundle(sim.grid, sim.mca)
    return cpl[10], cpl[11], cpl[13]


def _interior(part, key, lat):
    """Interface node not at the end of its face (ends meet the block's free corners)."""
    li, row = key
    if lat.kind == "hex_x":
        return lat.periodic_x or 0 < part.local_to_global_col(li) < part.geom.nxz
    return 0 < row < part.geom.ny


def _spread(positions, h, n_nodes, loads):
    """Largest relative departure from their mean of the interior node forces that point
    loads ``loads`` at ``positions`` (m along a face, first node at 0) give through linear
    interpolation."""
    from hpc_mca.coupling.lattice import interface_weight

    left, xi = interface_weight(positions, 0.0, h)
    f = np.zeros(n_nodes + 2)
    np.add.at(f, left, (1.0 - xi) * loads)
    np.add.at(f, left + 1, xi * loads)
    inner = f[2:n_nodes - 2]
    return float(np.abs(inner / inner.mean() - 1.0).max())


@pytest.mark.parametrize("n_sub", [1, 2, 3])
def test_only_the_close_packed_direction_passes_the_patch_test(n_sub):
    # Why hex_x is refused at a vertical face (hex_y at a horizontal one): across the rows
    # the automata on the face lie sqrt(3)/2 d apart, incommensurate with h = N d. Under a
    # uniform stress each carries the traction on its share of the face (a half automaton
    # 2/3 of a row spacing pair, the shifted row's cell edge 1/3); through the linear
    # weights the interface nodes then get forces that differ by 30 / 6 / 3.5 % (N = 1 / 2
    # / 3) although the grid's own node forces are equal: no uniform state is an
    # equilibrium, the joint fails the patch test. Along the rows (the admitted
    # orientation) xi = i/N and the node forces are equal to round-off. Bars: > 3 % and
    # < 1e-12.
    h, n = 1.0, 200
    d = h / n_sub
    s = 0.5 * SQ3 * d
    rows = np.arange(0.0, n * h, s)
    loads = np.where(np.arange(len(rows)) % 2 == 0, 2.0, 1.0)
    assert _spread(rows, h, n, loads) > 0.03
    along = np.arange(n * n_sub) * d
    assert _spread(along, h, n, np.ones(len(along))) < 1e-12


def _write(tmp_path, text):
    path = tmp_path / "job.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("packing,axis,kinds,what", [
    ("hex_x", "x", ("grid", "mca"), "vertical face x = 0.012"),
    ("hex_y", "y", ("grid", "mca"), "horizontal face y = 0.012"),
    ("hex_y", "y", ("mca", "grid"), "horizontal face y = 0.012")])
def test_other_orientations_are_input_errors(tmp_path, packing, axis, kinds, what):
    name = "far" if kinds[1] == "mca" else "near"
    # one line, exit 2, the block and the key named, nothing written
    job = _write(tmp_path, plane_wave_job(packing=packing, axis=axis, kinds=kinds, length=12))
    res = run_cli(["run", str(job), "--out", str(tmp_path / "out")], cwd=tmp_path)
    assert res.returncode == 2, res.stderr
    err = res.stderr.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert f"mca block '{name}'" in err and f"packing = '{packing}'" in err, err
    assert what in err, err
    assert not (tmp_path / "out").exists()


def test_hex_between_two_grid_rows_is_an_input_error(tmp_path):
    # a hex_x layer between two grids (the friction sandwich): its rows are sqrt(3)/2 d
    # apart, so at most one of the two node rows can lie on a row
    text = plane_wave_job(packing="hex_x", axis="y", kinds=("grid", "mca"), length=12)
    text = text.replace('name = "far"', 'name = "layer"') + """
[[blocks]]
name = "top"
kind = "grid"
material = "steel"
x = [0.0, 0.004]
y = [0.024, 0.03]
cell = 0.001
"""
    res = run_cli(["check", str(_write(tmp_path, text)), "--no-calibrate"], cwd=tmp_path)
    assert res.returncode == 2, res.stdout + res.stderr
    err = res.stderr.strip()
    assert len(err.splitlines()) == 1
    assert "mca block 'layer'" in err and "two parallel faces" in err and "packing" in err, err


def test_hex_y_vertical_is_the_transpose_of_hex_x_horizontal():
    # the two admitted hex orientations are one construction with the axes swapped: the
    # automata, their masses and inertias, the pairs' areas and Love weights, the coupled
    # row and its weights (non-periodic blocks, so that the two scenes are exact
    # transposes; round-off bar)
    def scene(packing):
        lx, ly = (0.004, 0.012) if packing == "hex_x" else (0.012, 0.004)
        ax = "y" if packing == "hex_x" else "x"
        blocks = f"""
[[blocks]]
name = "g"
kind = "grid"
material = "steel"
x = [0.0, {lx if ax == 'y' else 0.006}]
y = [0.0, {0.006 if ax == 'y' else ly}]
cell = 0.001
[[blocks]]
name = "m"
kind = "mca"
material = "steel"
packing = "{packing}"
x = [{0.0 if ax == 'y' else 0.006}, {lx if ax == 'y' else 0.012}]
y = [{0.006 if ax == 'y' else 0.0}, {0.012 if ax == 'y' else ly}]
cell = 0.0005
"""
        text = ("[time]\nsteps = 1\ncourant = 0.5\n[[materials]]\nname = \"steel\"\n"
                "density = 7800.0\nyoung = 210e9\npoisson = 0.3\n" + blocks +
                "[mca]\ncontacts = false\n")
        return _system(text)

    _, _, sx, tx = scene("hex_x")
    _, _, sy, ty = scene("hex_y")

    def rows(s, swap):
        a = s.a
        x, y = (a["y"], a["x"]) if swap else (a["x"], a["y"])
        return np.round(np.stack([x, y, a["mass"], a["inertia"], a["vol"],
                                  a["coupled"].astype(float)], axis=1), 15)

    def pairs(s, swap):
        a, p = s.a, s.p
        key = np.stack([a["y" if swap else "x"], a["x" if swap else "y"]], axis=1)
        out = []
        for i, j, S, wi, wj in zip(p["i"], p["j"], p["S"], p["w_ij"], p["w_ji"]):
            ends = sorted([(tuple(np.round(key[i], 12)), wi), (tuple(np.round(key[j], 12)),
                                                              wj)])
            out.append((ends[0][0], ends[1][0], round(S, 15), round(ends[0][1], 12),
                        round(ends[1][1], 12)))
        return sorted(out)

    ra, rb = rows(sx, False), rows(sy, True)
    ra = ra[np.lexsort(ra.T[::-1])]
    rb = rb[np.lexsort(rb.T[::-1])]
    assert np.array_equal(ra, rb)
    assert pairs(sx, False) == pairs(sy, True)
    assert np.allclose(np.sort(tx["xi"]), np.sort(ty["xi"]))


@pytest.mark.slow
@pytest.mark.parametrize("wave,comp", [("P", "vx"), ("S", "vy")])
def test_vertical_hex_y_interface_plane_wave(tmp_path, wave, comp):
    # hex_y at a vertical interface (d = h), P or S pulse along x from the grid, against the bars
    # of the horizontal case. The strip's long sides are zig-zag cuts of the lattice (the
    # shifted columns' cells end there), which the rollers do not turn into mirror planes,
    # so the strip is 180 zones wide and its centre line is reached by what the automata's
    # sides send only after the windows (first arrival from a corner of the interface:
    # sqrt(50^2 + 90^2) zones vs the echo's 50 plus the window's 51). L = 100 zones each
    # side. Measured: R 0.32 % (hex_x horizontal 0.30 %), transmitted vs pure grid 0.4 %.
    # Bars 0.8 %, 1 %. (The other direction needs a source in the automata, whose sides
    # then radiate from the start: the corners of the source reach the centre line within
    # the echo window unless the strip is ~400 zones wide; MCA -> grid is checked on hex_x,
    # the same joint, in tests/test_coupling.py.) S: the rollers hold v_x on the long sides,
    # the S pulse (v_y) runs 1.87 x longer; the strip is as wide as for P, whose corner
    # arrivals come sooner. Measured S: R 0.18 %, transmitted vs pure grid 0.50 % (hex_x
    # horizontal S: 0.076 %, 0.50 %).
    kw = dict(wave=wave, packing="hex_y", axis="x", width=180, length=100)
    hyb = run_inprocess(plane_wave_job(kinds=("grid", "mca"), **kw), tmp_path, out="hyb")
    a = read_sensors(hyb.out_dir)
    r = reflection(a, wave, comp, 20, source_zones=100)
    print(f"hex_y vertical {wave}: reflected {r:.3%}")
    assert 1e-4 < r < 0.008, f"reflected {r:.3%}"
    ref = run_inprocess(plane_wave_job(kinds=("grid", "grid"),
                                       courant=0.4 * hyb.m.dt_mca / hyb.m.dt_grid0, **kw),
                        tmp_path, out="ref")
    b = read_sensors(ref.out_dir)
    c, f, delay = pulse(wave, 20, H)
    auto = hyb.mca.sys.a
    x_read = float(auto["x"][auto["gid"] == hyb.m.sensors.mca_gids[2]][0])
    shift = (102 * H - x_read) / c
    t0 = delay + 102 * H / c
    tt = np.linspace(t0 - 2 / f, t0 + 2 / f, 400)
    va = CubicSpline(a.time.values, a[comp].values[:, 2])(tt - shift)
    vb = CubicSpline(b.time.values, b[comp].values[:, 2])(tt)
    err = np.sqrt(np.sum((va - vb) ** 2) / np.sum(vb ** 2))
    print(f"hex_y vertical {wave}: transmitted L2 misfit {err:.2%}")
    assert err < 0.01, f"transmitted L2 misfit {err:.2%}"


@pytest.mark.parametrize("wave,comp,n_sub", [
    ("P", "vx", 2), ("S", "vy", 2),
    pytest.param("P", "vx", 3, marks=pytest.mark.extended),
    pytest.param("S", "vy", 3, marks=pytest.mark.extended)])
def test_vertical_hex_y_small_automata(tmp_path, wave, comp, n_sub):
    # hex_y at the vertical joint with automata d = h/2, h/3 (the N admitted there), grid ->
    # automata: the construction of test_vertical_hex_y_interface_plane_wave, whose strip
    # width keeps the zig-zag sides' radiation out of the windows for every d (it depends
    # on distances in zones, not in automata). Bar of issue 12 for N = 2, 3: 1 %. Measured
    # 2026-12-18: P 0.50 / 0.53 %, S 0.35 / 0.46 % (hex_x at the horizontal joint, its
    # transpose up to the sides: P 0.46 / 0.49 %, S 0.37 / 0.45 %); 26 / 52 s for N = 2,
    # 87 / 156 s for N = 3 (83 000 and 188 000 automata), so N = 3 is in the extended tier.
    kw = dict(wave=wave, packing="hex_y", axis="x", width=180, length=100, n_sub=n_sub)
    hyb = run_inprocess(plane_wave_job(kinds=("grid", "mca"), **kw), tmp_path, out="hyb")
    r = reflection(read_sensors(hyb.out_dir), wave, comp, 20, source_zones=100)
    print(f"hex_y vertical {wave} N={n_sub}: reflected {r:.3%}")
    assert 1e-4 < r < 0.01, f"hex_y vertical {wave} N={n_sub}: reflected {r:.3%}"


# --- plane-wave cases of issue 12 not covered in tests/test_coupling.py --------------------
# MCA -> grid across the hex_x joint with automata d = h/2, h/3 is
# tests/test_coupling.py:test_automata_to_grid_small_automata (with the square ones);
# the 30-degree P train onto small hex_x automata (N = 2, 3, extended tier) is
# tests/test_coupling.py:test_oblique_p_onto_small_automata, with the square ones
