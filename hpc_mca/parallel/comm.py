"""MPI communication of hpc_mca from Python.

With :mod:`hpc_mca.parallel.jitcomm` (the same exchanges called from compiled code) and
:mod:`hpc_mca.parallel.launcher` (the launcher check) these are the only modules that talk MPI.

Physics kernels never see a communicator: solvers call the small, buffer-based operations
below (halo exchange of column blocks, column hand-over between neighbours, reductions).

* :func:`init` starts MPI and installs an exception hook so that an uncaught exception on
  one rank prints that rank's message and aborts every rank instead of hanging the job.
* :class:`World` wraps ``COMM_WORLD`` with the few collectives the code needs.
"""
import sys
import traceback
from time import perf_counter

import numpy as np

from hpc_mca.parallel import tags

_WORLD = None


def init():
    """Start MPI (idempotent) and return the :class:`World`.

    An uncaught exception on any rank is printed with its rank prefix and then
    ``MPI_Abort`` is called, so a failure on one rank never leaves the others waiting.
    """
    global _WORLD
    if _WORLD is not None:
        return _WORLD
    from mpi4py import MPI

    _WORLD = World(MPI.COMM_WORLD)
    if _WORLD.size > 1:
        previous = sys.excepthook

        def _abort_on_exception(exc_type, exc, tb):
            msg = "".join(traceback.format_exception(exc_type, exc, tb))
            sys.stderr.write(f"[rank {_WORLD.rank}/{_WORLD.size}] uncaught exception, "
                             f"aborting all ranks:\n{msg}")
            sys.stderr.flush()
            # give the launcher's output forwarding time to pass the message on before
            # MPI_Abort tears every process down (on a loaded node it otherwise loses it)
            import time
            time.sleep(1.0)
            try:
                MPI.COMM_WORLD.Abort(1)
            finally:
                previous(exc_type, exc, tb)

        sys.excepthook = _abort_on_exception
    return _WORLD


class Traffic:
    """Messages and bytes this rank sent, by kind (halo, stages, migration, handover,
    reductions, collectives, other): ``counts[kind] = [messages, bytes]``; and the wall
    seconds this rank spent in communication calls (``seconds``: waiting for the others
    included), so that a step's compute time is its wall time less this."""

    def __init__(self):
        self.counts = {}
        self.seconds = 0.0

    def add(self, kind, messages, nbytes):
        c = self.counts.setdefault(kind, [0, 0])
        c[0] += messages
        c[1] += nbytes

    def snapshot(self):
        return {k: list(v) for k, v in self.counts.items()}


class World:
    """Thin wrapper of an mpi4py communicator with the operations the solvers use."""

    def __init__(self, comm):
        from mpi4py import MPI

        self._mpi = MPI
        self.comm = comm
        self.rank = comm.Get_rank()
        self.size = comm.Get_size()
        self.traffic = Traffic()
        self._red_in = {}
        self._red_out = {}

    # -- collectives ----------------------------------------------------------------------
    def _reduce(self, values, op):
        n = len(values)
        buf = self._red_in.get(n)
        if buf is None:
            buf = self._red_in[n] = np.empty(n)
            self._red_out[n] = np.empty(n)
        buf[:] = values
        out = self._red_out[n]
        t0 = perf_counter()
        self.comm.Allreduce(buf, out, op=op)
        self.traffic.seconds += perf_counter() - t0
        self.traffic.add("reductions", 1, buf.nbytes)
        return out.copy()

    def min_array(self, values):
        """Element-wise global minimum of a small float64 array (exact, order free)."""
        return self._reduce(values, self._mpi.MIN)

    def sum_array(self, values):
        """Element-wise global sum of a small float64 array (diagnostics only)."""
        return self._reduce(values, self._mpi.SUM)

    def allgather(self, obj):
        self.traffic.add("collectives", 1, 0)
        return self.comm.allgather(obj)

    def gather(self, obj, root=0):
        self.traffic.add("collectives", 1, 0)
        return self.comm.gather(obj, root=root)

    def bcast(self, obj, root=0):
        self.traffic.add("collectives", 1, 0)
        return self.comm.bcast(obj, root=root)

    def barrier(self):
        self.comm.Barrier()

    def abort(self, code=1):
        self.comm.Abort(code)

    # -- neighbour exchange ---------------------------------------------------------------
    def exchange(self, sends, recvs, tag_base=0):
        """Non-blocking point-to-point exchange of contiguous numpy buffers.

        sends : list of (dest_rank, tag, array) — arrays must stay alive until return.
        recvs : list of (source_rank, tag, array) — filled in place.
        A message to this rank itself is a plain copy (periodic wrap on one rank).
        """
        requests = []
        local = {}
        for dest, tag, buf in sends:
            if dest == self.rank:
                local[tag] = buf
            else:
                requests.append(self.comm.Isend(buf, dest=dest, tag=tag_base + tag))
                self.traffic.add(tags.kind_of(tag), 1, buf.nbytes)
        for src, tag, buf in recvs:
            if src == self.rank:
                buf[...] = local[tag]
            else:
                requests.append(self.comm.Irecv(buf, source=src, tag=tag_base + tag))
        if requests:
            t0 = perf_counter()
            self._mpi.Request.Waitall(requests)
            self.traffic.seconds += perf_counter() - t0

    def exchange_objects(self, sends, recvs_from):
        """Neighbour exchange of small picklable objects (counts, metadata).

        sends : dict dest_rank -> object; recvs_from : list of source ranks.
        Returns dict source_rank -> object.
        """
        requests = []
        for dest, obj in sends.items():
            if dest != self.rank:
                requests.append(self.comm.isend(obj, dest=dest, tag=tags.OBJECTS))
                self.traffic.add("other", 1, 0)
        out = {}
        for src in recvs_from:
            out[src] = sends[src] if src == self.rank else \
                self.comm.recv(source=src, tag=tags.OBJECTS)
        for r in requests:
            r.wait()
        return out

    def persistent(self, sends, recvs):
        """A fixed exchange, started and completed as one by its ``run()``: persistent
        requests over the given buffers (which must stay where they are; rebuild the
        exchange when they are reallocated). sends / recvs as for :meth:`exchange`."""
        return PersistentExchange(self, sends, recvs)


class PersistentExchange:
    """Persistent point-to-point requests over fixed buffers (see World.persistent)."""

    def __init__(self, world, sends, recvs):
        MPI = world._mpi
        self._mpi = MPI
        self._copies = []
        local = {}
        self._requests = []
        self._traffic = world.traffic
        self._sent = {}
        # the messages to other ranks, as given (parallel.jitcomm moves the same buffers
        # from compiled code), and the copies to this rank itself
        self.sends, self.recvs, self.copies = [], [], self._copies
        for dest, tag, buf in sends:
            if dest == world.rank:
                local[tag] = buf
            else:
                self.sends.append((dest, tag, buf))
                self._requests.append(world.comm.Send_init(buf, dest=dest, tag=tag))
                c = self._sent.setdefault(tags.kind_of(tag), [0, 0])
                c[0] += 1
                c[1] += buf.nbytes
        self._sent = [(k, m, b) for k, (m, b) in self._sent.items()]
        for src, tag, buf in recvs:
            if src == world.rank:
                self._copies.append((local[tag], buf))
            else:
                self.recvs.append((src, tag, buf))
                self._requests.append(world.comm.Recv_init(buf, source=src, tag=tag))

    def run(self):
        for src, dst in self._copies:
            dst[...] = src
        if self._requests:
            t0 = perf_counter()
            self._mpi.Prequest.Startall(self._requests)
            self._mpi.Request.Waitall(self._requests)
            self._traffic.seconds += perf_counter() - t0
            for kind, m, b in self._sent:
                self._traffic.add(kind, m, b)

    def free(self):
        for r in self._requests:
            r.Free()
        self._requests = []


class SerialWorld:
    """Stand-in with the same interface for one process without MPI (tests, tools)."""

    rank = 0
    size = 1

    def __init__(self):
        self.traffic = Traffic()

    def min_array(self, values):
        return np.array(values, dtype=np.float64)

    def sum_array(self, values):
        return np.array(values, dtype=np.float64)

    def allgather(self, obj):
        return [obj]

    def gather(self, obj, root=0):
        return [obj]

    def bcast(self, obj, root=0):
        return obj

    def barrier(self):
        pass

    def abort(self, code=1):
        raise SystemExit(code)

    def exchange(self, sends, recvs, tag_base=0):
        local = {tag: buf for dest, tag, buf in sends}
        for src, tag, buf in recvs:
            buf[...] = local[tag]

    def exchange_objects(self, sends, recvs_from):
        return {src: sends[src] for src in recvs_from}

    def persistent(self, sends, recvs):
        return _LocalExchange(sends, recvs)


class _LocalExchange:
    """The one-process form of PersistentExchange: every message is a copy."""

    def __init__(self, sends, recvs):
        local = {tag: buf for dest, tag, buf in sends}
        self._copies = [(local[tag], buf) for src, tag, buf in recvs]

    def run(self):
        for src, dst in self._copies:
            dst[...] = src

    def free(self):
        pass
