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

__all__ = ["Block", "StreamBlock", "BlockWriter", "VTKHDFWriter", "write_vtkhdf", "VTK_VERTEX", "VTK_LINE", "VTK_QUAD"]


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


@dataclass
class StreamBlock:
    """A block given as ``pieces``: an iterable of dicts with any of "points" (n, 3),
    "cells" (types (m,), connectivity (k,), sizes (m,)), "point_data" / "cell_data"
    {name: rows} to append, or None (nothing: a piece another rank wrote); ``rows``: at
    most how many (points, cells, connectivity ids) it will have (sets the HDF5 chunks)."""
    name: str
    pieces: object
    rows: tuple = (None, None, None)


class BlockWriter:
    """One block of an open VTKHDF file, written a piece at a time (the snapshot writer
    streams the job through bounded buffers): :meth:`add_points`, :meth:`add_cells`,
    :meth:`add_point_data` / :meth:`add_cell_data` append; :meth:`close` sets the counts.
    The datasets are chunked and extendible (ParaView reads them as any other); ``rows``:
    at most how many points, cells and connectivity ids the block will have (the chunks
    are that long, up to CHUNK_ROWS rows: a small block stays small), None: unknown."""

    CHUNK_ROWS = 1 << 16

    def __init__(self, group, name, index, rows=(None, None, None)):
        self.name = name
        self.group = group
        group.attrs["Version"] = np.array(VERSION, dtype=np.int64)
        group.attrs["Type"] = _ascii("UnstructuredGrid")
        group.attrs["Index"] = np.int64(index)
        for key in ("NumberOfPoints", "NumberOfCells", "NumberOfConnectivityIds"):
            group.create_dataset(key, data=np.zeros(1, dtype=np.int64))
        self._rows = {"PointData": rows[0], "CellData": rows[1]}
        self._ds = {}
        for key, dtype, width, n in (("Points", np.float64, 3, rows[0]),
                                     ("Types", np.uint8, 0, rows[1]),
                                     ("Offsets", np.int64, 0, None if rows[1] is None
                                      else rows[1] + 1),
                                     ("Connectivity", np.int64, 0, rows[2])):
            self._ds[key] = self._extendible(group, key, dtype, (width,) if width else (), n)
        self._append(self._ds["Offsets"], np.zeros(1, np.int64))
        self._sub = {sub: group.create_group(sub, track_order=True)
                     for sub in ("PointData", "CellData", "FieldData")}
        self.n_points = self.n_cells = self.n_conn = 0
        self._counts = {"PointData": {}, "CellData": {}}

    @classmethod
    def _extendible(cls, group, key, dtype, tail, rows):
        chunks = True if rows is None else (int(min(max(rows, 1), cls.CHUNK_ROWS)),) + tail
        return group.create_dataset(key, shape=(0,) + tail, maxshape=(None,) + tail,
                                    dtype=dtype, chunks=chunks)

    @staticmethod
    def _append(ds, arr):
        n = ds.shape[0]
        if len(arr):
            ds.resize(n + len(arr), axis=0)
            ds[n:] = arr

    def add_points(self, pts):
        """pts : (n, 3) m."""
        pts = np.asarray(pts, dtype=np.float64).reshape(-1, 3)
        self._append(self._ds["Points"], pts)
        self.n_points += pts.shape[0]

    def add_cells(self, types, connectivity, sizes):
        """types (m,) VTK cell types, connectivity (k,) point indices (of the whole block),
        sizes (m,) points per cell."""
        self._append(self._ds["Types"], np.asarray(types, dtype=np.uint8))
        offsets = self.n_conn + np.cumsum(np.asarray(sizes, dtype=np.int64))
        self._append(self._ds["Offsets"], offsets)
        self._append(self._ds["Connectivity"], np.asarray(connectivity, dtype=np.int64))
        self.n_cells += len(types)
        self.n_conn += int(np.sum(sizes))

    def _add_data(self, sub, name, arr):
        arr = np.asarray(arr)
        g = self._sub[sub]
        if name not in g:
            self._extendible(g, name, arr.dtype, arr.shape[1:], self._rows[sub])
        self._append(g[name], arr)
        self._counts[sub][name] = self._counts[sub].get(name, 0) + arr.shape[0]

    def add_point_data(self, name, arr):
        self._add_data("PointData", name, arr)

    def add_cell_data(self, name, arr):
        self._add_data("CellData", name, arr)

    def close(self):
        for sub, n in (("PointData", self.n_points), ("CellData", self.n_cells)):
            for name, m in self._counts[sub].items():
                if m != n:
                    raise ValueError(f"{self.name}/{sub}/{name}: {m} values for {n}")
        self.group["NumberOfPoints"][0] = self.n_points
        self.group["NumberOfCells"][0] = self.n_cells
        self.group["NumberOfConnectivityIds"][0] = self.n_conn


class VTKHDFWriter:
    """An open VTKHDF partitioned dataset collection whose blocks (``names``, in this order)
    are written by :class:`BlockWriter` (``writer.blocks[name]``; ``rows``: per block, its
    BlockWriter's); ``attrs`` go to the root.
    A context manager: closing it closes the blocks and the file."""

    def __init__(self, path, names, attrs=None, rows=None):
        import h5py

        self.file = h5py.File(os.fspath(path), "w", track_order=True)
        root = self.file.create_group("VTKHDF", track_order=True)
        root.attrs["Version"] = np.array(VERSION, dtype=np.int64)
        root.attrs["Type"] = _ascii("PartitionedDataSetCollection")
        assembly = root.create_group("Assembly", track_order=True)
        self.blocks = {}
        for k, name in enumerate(names):
            self.blocks[name] = BlockWriter(root.create_group(name, track_order=True), name, k,
                                            (rows or {}).get(name, (None, None, None)))
            node = assembly.create_group(name, track_order=True)
            node[name] = h5py.SoftLink(f"/VTKHDF/{name}")
        for key, value in (attrs or {}).items():
            self.file.attrs[key] = value

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        try:
            if exc_type is None:
                for blk in self.blocks.values():
                    blk.close()
        finally:
            self.file.close()


def write_vtkhdf(path, blocks, attrs=None):
    """Write ``blocks`` (list of :class:`Block` or :class:`StreamBlock`) to ``path`` as one
    VTKHDF partitioned dataset collection; ``attrs`` go to the root group (e.g. time, step,
    job name)."""
    rows = {b.name: b.rows if isinstance(b, StreamBlock) else
            (len(b.points), b.n_cells, len(b.connectivity)) for b in blocks}
    with VTKHDFWriter(path, [b.name for b in blocks], attrs, rows) as w:
        for blk in blocks:
            out = w.blocks[blk.name]
            pieces = blk.pieces if isinstance(blk, StreamBlock) else [
                {"points": blk.points,
                 "cells": (blk.types, blk.connectivity, np.diff(blk.offsets)),
                 "point_data": blk.point_data, "cell_data": blk.cell_data}]
            for piece in pieces:
                if piece is None:
                    continue
                if "points" in piece:
                    out.add_points(piece["points"])
                if "cells" in piece:
                    out.add_cells(*piece["cells"])
                for name, arr in piece.get("point_data", {}).items():
                    out.add_point_data(name, arr)
                for name, arr in piece.get("cell_data", {}).items():
                    out.add_cell_data(name, arr)
