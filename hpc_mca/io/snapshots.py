"""Field snapshots: the whole domain (grid nodes and zones, automata) at set times.

One netCDF file per snapshot, ``snapshots/snap_<step>.nc``, that ``xarray.open_dataset``
opens (format version 1):

* per grid part p: node variables ``grid<p>_x``, ``grid<p>_y`` (present position, m),
  ``grid<p>_vx``, ``grid<p>_vy`` (m s-1) on dims (``grid<p>_i``, ``grid<p>_j``), zone
  variables ``grid<p>_stress_intensity``, ``grid<p>_pressure`` (Pa) on
  (``grid<p>_k``, ``grid<p>_l``);
* automata: ``mca_gid``, ``mca_x``, ``mca_y``, ``mca_vx``, ``mca_vy``, ``mca_d`` (size),
  ``mca_stress_intensity``, ``mca_pressure`` on dim ``automaton`` (sorted by gid);
* attributes: time (s), step, job name, number of grid parts, format version.

Rank 0 writes from gathered arrays: fine for the snapshot sizes this is meant for (maps of
the wave field); long runs checkpoint through :mod:`hpc_mca.io.checkpoint` instead.
"""
import os

import numpy as np

from hpc_mca.grid import layout as L
from hpc_mca.grid.probe import stress_intensity

FORMAT_VERSION = 1


def snapshot_path(out_dir, step):
    return os.path.join(out_dir, "snapshots", f"snap_{step:09d}.nc")


def write_snapshot(path, state, meta):
    """Write the gathered ``state`` (global index order, see ``gather_state`` of the
    engine) described by ``meta``: {"time": s, "step": int, "job_name": str,
    "geoms": list of grid PartGeometry}."""
    import netCDF4

    os.makedirs(os.path.dirname(path), exist_ok=True)
    tmp = path + ".tmp"
    with netCDF4.Dataset(tmp, "w", format="NETCDF4") as ds:
        ds.Conventions = "CF-1.8"
        ds.format_version = FORMAT_VERSION
        ds.time = float(meta["time"])
        ds.step = int(meta["step"])
        ds.job_name = meta["job_name"]
        geoms = meta["geoms"]
        ds.grid_parts = len(geoms)
        for p, g in enumerate(geoms):
            nodes = state[f"part{p}_nodes"]
            zones = state[f"part{p}_zones"]
            ni = nodes.shape[0] + (1 if g.periodic else 0)      # close the periodic seam
            if g.periodic:
                nodes = np.concatenate([nodes, nodes[:1]], axis=0)
            ds.createDimension(f"grid{p}_i", ni)
            ds.createDimension(f"grid{p}_j", nodes.shape[1])
            ds.createDimension(f"grid{p}_k", zones.shape[0])
            ds.createDimension(f"grid{p}_l", zones.shape[1])
            cols = np.arange(ni)
            rows = np.arange(nodes.shape[1])
            x = g.x0 + cols[:, None] * g.h + nodes[..., L.N_DX]
            y = g.y0 + rows[None, :] * g.h + nodes[..., L.N_DY]
            for name, vals, units in (("x", x, "m"), ("y", y, "m"),
                                      ("vx", nodes[..., L.N_VX], "m s-1"),
                                      ("vy", nodes[..., L.N_VY], "m s-1")):
                v = ds.createVariable(f"grid{p}_{name}", "f8", (f"grid{p}_i", f"grid{p}_j"))
                v.units = units
                v[:] = vals
            pr = zones[..., L.Z_P]
            si = stress_intensity(zones[..., L.Z_SXX] - pr, zones[..., L.Z_SYY] - pr,
                                  zones[..., L.Z_SZZ] - pr, zones[..., L.Z_SXY])
            active = zones[..., L.Z_MAT] >= 0
            for name, vals in (("stress_intensity", si), ("pressure", pr)):
                v = ds.createVariable(f"grid{p}_{name}", "f8", (f"grid{p}_k", f"grid{p}_l"),
                                      fill_value=np.nan)
                v.units = "Pa"
                v[:] = np.where(active, vals, np.nan)
        if "mca_a_gid" in state:
            n = len(state["mca_a_gid"])
            ds.createDimension("automaton", n)
            for name, key, units in (("gid", "gid", "1"), ("x", "x", "m"), ("y", "y", "m"),
                                     ("vx", "vx", "m s-1"), ("vy", "vy", "m s-1"),
                                     ("d", "d", "m"), ("stress_intensity", "sint", "Pa")):
                vals = state[f"mca_a_{key}"]
                v = ds.createVariable(f"mca_{name}", "i8" if name == "gid" else "f8",
                                      ("automaton",))
                v.units = units
                v[:] = vals
            v = ds.createVariable("mca_pressure", "f8", ("automaton",))
            v.units = "Pa"
            v[:] = -state["mca_a_smean"]
    os.replace(tmp, path)
