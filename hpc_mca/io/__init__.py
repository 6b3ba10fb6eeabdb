"""io: sensor records (netCDF), field snapshots (netCDF and VTKHDF), checkpoints (HDF5).

A failed write raises :class:`OutputError` (an OSError with a one-line message naming the
file and the errno).
"""
from hpc_mca.io.errors import OutputError

__all__ = ["OutputError"]
