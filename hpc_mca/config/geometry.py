"""Whole-domain checks on the blocks: no overlaps, exact tiling of the bounding box,
one common grid cell size, grid-block edges on the grid lattice.

Tolerances: overlaps shorter than 1e-9 of the domain span are ignored (shared edges);
the tiling area check is 1e-9 relative; cell sizes agree to 1e-9 relative; lattice
positions agree to 1e-6 of a cell (the same tolerance as the "whole number of cells"
check on each block, which widens only where the rounding of the cell count itself is
larger).
"""
from __future__ import annotations

from typing import Sequence

from .errors import JobError
from .fields import fmt_num
from .model import Block

__all__ = ["check_blocks", "bounding_box", "AREA_RTOL", "CELL_RTOL", "LATTICE_TOL"]

AREA_RTOL = 1e-9
"""Relative tolerance of the tiling (area) check and of overlap lengths."""
CELL_RTOL = 1e-9
"""Relative tolerance for grid blocks sharing one cell size."""
LATTICE_TOL = 1e-6
"""Tolerance, in cells, for grid-block edges on the lattice and whole cell counts."""


def bounding_box(blocks: Sequence[Block]) -> tuple[float, float, float, float]:
    """(x0, x1, y0, y1) of the union of the blocks, m."""
    return (min(b.x0 for b in blocks), max(b.x1 for b in blocks),
            min(b.y0 for b in blocks), max(b.y1 for b in blocks))


def _rect(x0: float, x1: float, y0: float, y1: float) -> str:
    return f"x in [{fmt_num(x0)}, {fmt_num(x1)}], y in [{fmt_num(y0)}, {fmt_num(y1)}]"


def _off_lattice(coord: float, origin: float, cell: float) -> bool:
    k = (coord - origin) / cell
    return abs(k - round(k)) > LATTICE_TOL


def check_blocks(blocks: Sequence[Block]) -> None:
    """Raise JobError (keys ``blocks[i]``, ``blocks``, ``blocks[i].cell``, ``blocks[i].x``
    / ``.y``) unless the blocks tile their bounding box and the grid blocks share a lattice."""
    X0, X1, Y0, Y1 = bounding_box(blocks)
    tol_x = AREA_RTOL * (X1 - X0)
    tol_y = AREA_RTOL * (Y1 - Y0)

    for j, bj in enumerate(blocks):
        for i in range(j):
            bi = blocks[i]
            w = min(bi.x1, bj.x1) - max(bi.x0, bj.x0)
            h = min(bi.y1, bj.y1) - max(bi.y0, bj.y0)
            if w > tol_x and h > tol_y:
                raise JobError(
                    f"'{bj.name}' overlaps blocks[{i}] '{bi.name}' (intersection "
                    f"{_rect(max(bi.x0, bj.x0), min(bi.x1, bj.x1), max(bi.y0, bj.y0), min(bi.y1, bj.y1))})",
                    key=f"blocks[{j}]")

    box_area = (X1 - X0) * (Y1 - Y0)
    covered = sum(b.area for b in blocks)
    if abs(covered - box_area) > AREA_RTOL * box_area:
        raise JobError(f"the blocks leave a gap; they must tile the rectangle "
                       f"{_rect(X0, X1, Y0, Y1)} "
                       f"(they cover {100 * covered / box_area:.6g}% of its area)", key="blocks")

    grids = [(i, b) for i, b in enumerate(blocks) if b.kind == "grid"]
    if not grids:
        return
    i0, first = grids[0]
    cell = first.cell
    for i, b in grids[1:]:
        if abs(b.cell - cell) > CELL_RTOL * cell:
            raise JobError(f"all grid blocks must share one cell size; blocks[{i0}] "
                           f"'{first.name}' has cell = {fmt_num(cell)}",
                           key=f"blocks[{i}].cell", value=b.cell)
    for i, b in grids:
        if _off_lattice(b.x0, X0, cell) or _off_lattice(b.x1, X0, cell):
            raise JobError(f"the edges of grid block '{b.name}' must lie on the grid lattice "
                           f"x = {fmt_num(X0)} + k*{fmt_num(cell)} (x_min of the domain + k*cell)",
                           key=f"blocks[{i}].x", value=[b.x0, b.x1])
        if _off_lattice(b.y0, Y0, cell) or _off_lattice(b.y1, Y0, cell):
            raise JobError(f"the edges of grid block '{b.name}' must lie on the grid lattice "
                           f"y = {fmt_num(Y0)} + k*{fmt_num(cell)} (y_min of the domain + k*cell)",
                           key=f"blocks[{i}].y", value=[b.y0, b.y1])
