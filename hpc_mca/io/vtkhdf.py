"""VTKHDF files (ParaView >= 5.12 opens them without a plugin), written with h5py.

A file holds a *partitioned dataset collection*: named blocks, each an unstructured grid
(points, cells of VTK cell types, point and cell data), listed flat in the file's assembly,
so ParaView shows one entry per block (e.g. ``grid0``, ``grid1``, ``automata``, ``links``)
and colours each by its own arrays. Layout (VTKHDF 2.1)::

    /VTKHDF                     attrs Version = [2, 1], Type = "PartitionedDataSetCollection"
      /Assembly/<block>/<block> soft link -> /VTKHDF/<block>
      /<block>                  attrs Version, Type = "UnstructuredGrid", Index
        NumberOfPoints (1,), NumberOfCells (1,), NumberOfConnectivityIds (1,)
        Points (n, 3) f8, Types (m,) u1, Offsets (m + 1,) i8, Connectivity (k,) i8
        PointData/<name> (n,) or (n, c),  CellData/<name> (m,) or (m, c),  FieldData/

    >>> import numpy as np
    >>> blk = Block("line", np.zeros((2, 3)), np.array([VTK_LINE], np.uint8),
    ...             np.array([0, 1]), np.array([0, 2]))
    >>> blk.n_cells
    1
"""
import os
from dataclasses import dataclass, field

import numpy as np

VTK_VERTEX, VTK_LINE, VTK_QUAD = 1, 3, 9
VERSION = (2, 1)

__all__ = ["Block", "write_vtkhdf", "VTK_VERTEX", "VTK_LINE", "VTK_QUAD"]


@dataclass
class Block:
    """One unstructured grid: ``points`` (n, 3) m, cell ``types`` (m,) uint8 (VTK cell
    types), ``connectivity`` (k,) point indices of all cells one after the other,
    ``offsets`` (m + 1,) where each cell's points start (offsets[-1] = k), and
    ``point_data`` / ``cell_data``: {name: (n,) or (n, c) array}."""
    name: str
    points: np.ndarray
    types: np.ndarray
    connectivity: np.ndarray
    offsets: np.ndarray
    point_data: dict = field(default_factory=dict)
    cell_data: dict = field(default_factory=dict)

    @property
    def n_cells(self):
        return int(len(self.types))


def _ascii(text):
    # VTK reads the Type attribute as a fixed-length ASCII string, not a variable-length one
    return np.bytes_(text.encode("ascii"))


def _write_block(group, blk, index):
    group.attrs["Version"] = np.array(VERSION, dtype=np.int64)
    group.attrs["Type"] = _ascii("UnstructuredGrid")
    group.attrs["Index"] = np.int64(index)
    pts = np.asarray(blk.points, dtype=np.float64).reshape(-1, 3)
    group.create_dataset("NumberOfPoints", data=np.array([pts.shape[0]], dtype=np.int64))
    group.create_dataset("NumberOfCells", data=np.array([blk.n_cells], dtype=np.int64))
    group.create_dataset("NumberOfConnectivityIds",
                         data=np.array([len(blk.connectivity)], dtype=np.int64))
    group.create_dataset("Points", data=pts)
    group.create_dataset("Types", data=np.asarray(blk.types, dtype=np.uint8))
    group.create_dataset("Offsets", data=np.asarray(blk.offsets, dtype=np.int64))
    group.create_dataset("Connectivity", data=np.asarray(blk.connectivity, dtype=np.int64))
    for sub, data, n in (("PointData", blk.point_data, pts.shape[0]),
                         ("CellData", blk.cell_data, blk.n_cells)):
        g = group.create_group(sub, track_order=True)
        for name, arr in data.items():
            arr = np.asarray(arr)
            if arr.shape[0] != n:
                raise ValueError(f"{blk.name}/{sub}/{name}: {arr.shape[0]} values for {n}")
            g.create_dataset(name, data=arr)
    group.create_group("FieldData", track_order=True)


def write_vtkhdf(path, blocks, attrs=None):
    """Write ``blocks`` (list of :class:`Block`) to ``path`` as one VTKHDF partitioned
    dataset collection; ``attrs`` go to the root group (e.g. time, step, job name)."""
    import h5py

    with h5py.File(os.fspath(path), "w", track_order=True) as f:
        root = f.create_group("VTKHDF", track_order=True)
        root.attrs["Version"] = np.array(VERSION, dtype=np.int64)
        root.attrs["Type"] = _ascii("PartitionedDataSetCollection")
        assembly = root.create_group("Assembly", track_order=True)
        for k, blk in enumerate(blocks):
            _write_block(root.create_group(blk.name, track_order=True), blk, k)
            node = assembly.create_group(blk.name, track_order=True)
            node[blk.name] = h5py.SoftLink(f"/VTKHDF/{blk.name}")
        for key, value in (attrs or {}).items():
            f.attrs[key] = value
