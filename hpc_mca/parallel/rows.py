"""Collectives for moving rows of row-distributed arrays between ranks (checkpoint I/O).

:class:`RowGroup` wraps the communicator of one checkpoint operation: an mpi4py
communicator, an :class:`hpc_mca.parallel.comm.World`, a ``SerialWorld`` or None (one
process). It offers the few collectives the checkpoint writer and reader need
(allgather, bcast, alltoall of counts, alltoallv of bytes); with one process they are plain
copies. mpi4py is imported only inside :meth:`RowGroup.alltoallv`, when a communicator of
several ranks is in use, so this module is importable without MPI.

Sizes are in bytes; every count and displacement handed to MPI is a C int (< 2**31): the
caller splits larger transfers into rounds (``hpc_mca.io.checkpoint`` does).
"""
from __future__ import annotations

import numpy as np

__all__ = ["RowGroup", "unwrap_comm", "displacements"]


def unwrap_comm(comm):
    """The mpi4py communicator inside ``comm`` (mpi4py comm, World, SerialWorld or None);
    None for one process without MPI. TypeError for anything else."""
    if comm is None or hasattr(comm, "Get_size"):
        return comm
    inner = getattr(comm, "comm", None)
    if inner is not None and hasattr(inner, "Get_size"):
        return inner                                 # hpc_mca.parallel.comm.World
    if getattr(comm, "size", None) == 1:
        return None                                  # hpc_mca.parallel.comm.SerialWorld
    raise TypeError(f"not a communicator: {comm!r}")


def displacements(counts):
    """Exclusive prefix sum of ``counts`` as int64: where each rank's part starts."""
    counts = np.asarray(counts, dtype=np.int64)
    return np.concatenate(([0], np.cumsum(counts)[:-1])).astype(np.int64)


class RowGroup:
    """The ranks taking part in one checkpoint operation.

    Attributes: ``comm`` (mpi4py communicator or None), ``rank``, ``size``, ``is_root``.
    """

    def __init__(self, comm):
        self.comm = unwrap_comm(comm)
        self.rank = 0 if self.comm is None else self.comm.Get_rank()
        self.size = 1 if self.comm is None else self.comm.Get_size()
        self._buffers = {}

    def _buffer(self, key, nbytes):
        """A receive buffer of nbytes, reused between rounds (fresh memory would cost page
        faults on every round); valid until the next call with the same key."""
        buf = self._buffers.get(key)
        if buf is None or buf.size < nbytes:
            buf = self._buffers[key] = np.empty(nbytes, dtype=np.uint8)
        return buf[:nbytes]

    @property
    def is_root(self):
        return self.rank == 0

    def allgather(self, obj):
        """Every rank's ``obj`` (picklable), in rank order, on every rank."""
        return [obj] if self.comm is None else self.comm.allgather(obj)

    def bcast(self, obj):
        """Rank 0's ``obj`` on every rank."""
        return obj if self.comm is None else self.comm.bcast(obj, root=0)

    def alltoall(self, counts):
        """counts[d] (int64, one per rank) goes to rank d; returns what each rank sent here."""
        counts = np.ascontiguousarray(counts, dtype=np.int64)
        if self.comm is None:
            return counts.copy()
        out = np.empty_like(counts)
        self.comm.Alltoall(counts, out)
        return out

    def alltoallv(self, send, counts, displs, recv_counts, key="data"):
        """Personalised all-to-all of bytes: ``send[displs[d]:displs[d] + counts[d]]`` (a 1-D
        uint8 buffer) goes to rank d, ``recv_counts[s]`` bytes come from rank s. Returns the
        bytes received, in source-rank order. Every count and displacement is < 2**31."""
        counts = np.asarray(counts, dtype=np.int64)
        displs = np.asarray(displs, dtype=np.int64)
        if self.comm is None:
            return send[displs[0]:displs[0] + counts[0]]
        from mpi4py import MPI

        recv_counts = np.asarray(recv_counts, dtype=np.int64)
        recv = self._buffer(key, int(recv_counts.sum()))
        self.comm.Alltoallv([send, (counts, displs), MPI.BYTE],
                            [recv, (recv_counts, displacements(recv_counts)), MPI.BYTE])
        return recv
