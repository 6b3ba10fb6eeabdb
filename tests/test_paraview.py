"""Snapshots for ParaView: the VTKHDF twin of each snapshot, read back with VTK's own reader.

A small hand-made state: a periodic grid part (4 x 2 zones, one zone absent, nodes displaced
and moving) and 6 automata in two rows with links and one contact, the lower row anchored.
The reader must give the deformed grid as quads with the node and zone fields, the automata
as points with theirs (positions wrapped into the periodic domain), the body each automaton's
links reach, and the pairs as lines.
"""
import numpy as np
import pytest

vtk = pytest.importorskip("vtkmodules.vtkIOHDF")
from vtkmodules.util.numpy_support import vtk_to_numpy  # noqa: E402

from hpc_mca.grid import layout as L                    # noqa: E402
from hpc_mca.grid.part import PartGeometry              # noqa: E402
from hpc_mca.grid.probe import stress_intensity         # noqa: E402
from hpc_mca.io.snapshots import write_snapshot         # noqa: E402

H = 1e-3                       # m, zone size
NXZ, NY = 4, 2


def make_state():
    g = PartGeometry(index=0, x0=0.0, y0=0.0, h=H, nxz=NXZ, ny=NY, periodic=True,
                     zone_material=np.zeros((NXZ, NY), np.int32))
    rng = np.random.default_rng(3)
    nodes = np.zeros((NXZ, NY + 1, L.NODE_NF))          # periodic: n_node_cols = nxz
    nodes[..., L.N_DX] = 1e-5 * rng.standard_normal((NXZ, NY + 1))
    nodes[..., L.N_DY] = 1e-5 * rng.standard_normal((NXZ, NY + 1))
    nodes[..., L.N_VX] = rng.standard_normal((NXZ, NY + 1))
    nodes[..., L.N_VY] = rng.standard_normal((NXZ, NY + 1))
    zones = np.zeros((NXZ, NY, L.ZONE_NF))
    for f in (L.Z_SXX, L.Z_SYY, L.Z_SXY, L.Z_SZZ, L.Z_P):
        zones[..., f] = 1e8 * rng.standard_normal((NXZ, NY))
    zones[3, 1, L.Z_MAT] = -1                           # no zone there
    # automata: rows at y = 2.5 and 3.5 mm, x = 0.5, 1.5, 4.6 mm (the last one beyond the
    # period of 4 mm: stored unwrapped, as the engine does)
    x = np.array([0.5, 1.5, 4.6, 0.5, 1.5, 4.6]) * 1e-3
    y = np.array([2.5, 2.5, 2.5, 3.5, 3.5, 3.5]) * 1e-3
    n = x.size
    state = {"part0_nodes": nodes, "part0_zones": zones,
             "mca_a_gid": np.arange(n), "mca_a_x": x, "mca_a_y": y,
             "mca_a_vx": np.arange(n) * 0.1, "mca_a_vy": -np.arange(n) * 0.1,
             "mca_a_d": np.full(n, 1e-3), "mca_a_sint": np.arange(n) * 1e7,
             "mca_a_smean": -np.arange(n) * 1e6, "mca_a_mat": np.zeros(n, np.int64),
             "mca_a_coupled": np.zeros(n, np.int8),
             # links 0-1 (lower row), 3-4 (upper row), 1-4 linked across, contact 2-5;
             # automata 2 and 5 are linked to nothing: loose
             "mca_p_gid_i": np.array([0, 1, 2, 3]), "mca_p_gid_j": np.array([1, 4, 5, 4]),
             "mca_p_state": np.array([1, 1, 0, 1], np.int8)}
    anchor = np.array([True, False, False, False, False, False])
    side = np.array([0, 0, 0, 1, 1, 1], np.int8)
    meta = {"time": 2e-6, "step": 11, "job_name": "pv", "geoms": [g],
            "anchor": anchor, "contact_side": side}
    return state, meta, g


def read(path):
    r = vtk.vtkHDFReader()
    r.SetFileName(str(path))
    r.Update()
    out = r.GetOutput()
    blocks = {}
    for i in range(out.GetNumberOfPartitionedDataSets()):
        blocks[out.GetMetaData(i).Get(out.NAME())] = out.GetPartition(i, 0)
    return blocks


def arr(data, name):
    a = data.GetArray(name)
    assert a is not None, name
    return vtk_to_numpy(a)


def test_vtkhdf_snapshot_reads_back(tmp_path):
    state, meta, g = make_state()
    path = tmp_path / "snapshots" / "snap_000000011.nc"
    write_snapshot(str(path), state, meta)
    blocks = read(tmp_path / "snapshots" / "snap_000000011.vtkhdf")
    assert set(blocks) == {"grid0", "automata", "links"}

    grid = blocks["grid0"]
    # the periodic seam closed: 5 node columns x 3 rows; 7 of the 8 zones exist
    assert grid.GetNumberOfPoints() == 15 and grid.GetNumberOfCells() == 7
    pts = vtk_to_numpy(grid.GetPoints().GetData())
    nodes = np.concatenate([state["part0_nodes"], state["part0_nodes"][:1]], axis=0)
    want_x = (np.arange(NXZ + 1)[:, None] * H + nodes[..., L.N_DX]).ravel()
    want_y = (np.arange(NY + 1)[None, :] * H + nodes[..., L.N_DY]).ravel()
    np.testing.assert_allclose(pts[:, 0], want_x, rtol=0, atol=1e-15)
    np.testing.assert_allclose(pts[:, 1], want_y, rtol=0, atol=1e-15)
    vel = arr(grid.GetPointData(), "velocity")
    np.testing.assert_array_equal(vel[:, 0], nodes[..., L.N_VX].ravel())
    np.testing.assert_array_equal(vel[:, 1], nodes[..., L.N_VY].ravel())
    # zone fields on the cells, in the order of the existing zones (column-major k, l)
    z = state["part0_zones"]
    p = z[..., L.Z_P]
    si = stress_intensity(z[..., L.Z_SXX] - p, z[..., L.Z_SYY] - p, z[..., L.Z_SZZ] - p,
                          z[..., L.Z_SXY])
    k, l_ = np.nonzero(z[..., L.Z_MAT] >= 0)
    np.testing.assert_allclose(arr(grid.GetCellData(), "stress_intensity"), si[k, l_])
    np.testing.assert_allclose(arr(grid.GetCellData(), "pressure"), p[k, l_])
    # each quad is the zone's four nodes, counter-clockwise: its signed area is positive
    # and equals the shoelace area of those node positions
    for c in range(grid.GetNumberOfCells()):
        ids = [grid.GetCell(c).GetPointId(m) for m in range(4)]
        assert ids[0] == k[c] * (NY + 1) + l_[c]
        xy = pts[ids, :2]
        area = 0.5 * np.sum(xy[:, 0] * np.roll(xy[:, 1], -1) - np.roll(xy[:, 0], -1) * xy[:, 1])
        assert area == pytest.approx(H * H, rel=0.1)

    auto = blocks["automata"]
    assert auto.GetNumberOfPoints() == 6 and auto.GetNumberOfCells() == 6
    apts = vtk_to_numpy(auto.GetPoints().GetData())
    # 4.6 mm wraps to 0.6 mm in the 4 mm period
    np.testing.assert_allclose(apts[:, 0], [0.5e-3, 1.5e-3, 0.6e-3] * 2, atol=1e-15)
    pd = auto.GetPointData()
    np.testing.assert_array_equal(arr(pd, "diameter"), state["mca_a_d"])
    np.testing.assert_array_equal(arr(pd, "stress_intensity"), state["mca_a_sint"])
    np.testing.assert_array_equal(arr(pd, "pressure"), -state["mca_a_smean"])
    np.testing.assert_array_equal(arr(pd, "velocity")[:, 0], state["mca_a_vx"])
    np.testing.assert_array_equal(arr(pd, "contact_side"), meta["contact_side"])
    # links: 0-1 lower body (anchored); 4 is one link from 1 and none from an upper
    # anchor (the job names none above) -> lower; 3 is linked to 4 -> lower too; 2 and 5
    # are linked to nothing -> loose (3)
    np.testing.assert_array_equal(arr(pd, "linked_to"), [0, 0, 3, 0, 0, 3])

    links = blocks["links"]
    assert links.GetNumberOfCells() == 4
    np.testing.assert_array_equal(arr(links.GetCellData(), "state"), [1, 1, 0, 1])


def test_netcdf_twin_carries_the_same_scene(tmp_path):
    import xarray as xr

    state, meta, g = make_state()
    path = tmp_path / "snap.nc"
    write_snapshot(str(path), state, meta)
    with xr.open_dataset(path) as ds:
        assert ds.attrs["periodic_x"] == 1
        assert (ds.attrs["x_min"], ds.attrs["x_max"]) == (0.0, NXZ * H)
        np.testing.assert_allclose(ds.mca_x.values, [0.5e-3, 1.5e-3, 0.6e-3] * 2, atol=1e-15)
        np.testing.assert_array_equal(ds.pair_state.values, [1, 1, 0, 1])
        np.testing.assert_array_equal(ds.mca_anchor.values, meta["anchor"])
        # a periodic grid's first node column is repeated at x + L
        np.testing.assert_allclose(ds.grid0_x.values[-1], ds.grid0_x.values[0] + NXZ * H)
