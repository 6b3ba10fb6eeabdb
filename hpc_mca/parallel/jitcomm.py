"""Compiled neighbour exchanges and reductions (numba-mpi), for the compiled step on P ranks.

The staged path moves its fixed per-step messages with mpi4py persistent requests
(:class:`~hpc_mca.parallel.comm.PersistentExchange`) from Python. The compiled block on
several ranks (:mod:`hpc_mca.engine.rank_block`) moves the *same* buffers, with the same
tags, from nopython code through numba-mpi, so that K steps run in one call:

* :func:`plan_of` turns a persistent exchange into a *plan*, a tuple of arrays a compiled
  function can take: per message the peer rank and the [lo, hi) range of the flat send or
  receive buffer, the tag, the two flat buffers and the traffic kind;
* :func:`exchange` posts the plan's receives and sends and waits for them;
* :func:`min_reduce` is the step's one element-wise global minimum.

Both count what they send into ``traffic`` (int64 (N_KINDS, 2): messages, bytes, by the
kinds of :data:`KINDS`, the same kinds as :class:`~hpc_mca.parallel.comm.Traffic`) and the
wall seconds spent in them into ``seconds[0]`` (numba-mpi's ``wtime``), so summary.json's
counts and its compute vs communication split stay what they are on the staged path.

numba-mpi binds MPI through ctypes pointers, which numba cannot write to its on-disk cache:
functions that call these are compiled at the first block of every run (a few seconds).
Only ``COMM_WORLD`` is used, as by :class:`~hpc_mca.parallel.comm.World`.
"""
import numba_mpi as nm
import numpy as np
from numba import njit
from numba_mpi.common import RequestType

from hpc_mca.parallel import tags

KINDS = ("halo", "stages", "reductions")
K_HALO, K_STAGES, K_REDUCTIONS = 0, 1, 2
N_KINDS = len(KINDS)
OP_MIN = int(nm.Operator.MIN)       # the MPI_Op handle's address (passed in: not cached)


class PlanError(ValueError):
    """An exchange the compiled path cannot take (a message to this rank itself)."""


def _offset(buf, base):
    """Element offset of the view ``buf`` in the flat float64 buffer ``base``."""
    off = (buf.__array_interface__["data"][0] - base.__array_interface__["data"][0]) // 8
    if off < 0 or off + buf.size > base.size or not buf.flags.c_contiguous:
        raise PlanError("a message buffer is not a contiguous slice of the exchange buffer")
    return off


def plan_of(exchange, send_base, recv_base):
    """Plan of a PersistentExchange whose messages are slices of ``send_base`` and
    ``recv_base`` (float64, C-contiguous; any shape, used flat). ``exchange`` None (no
    neighbours) gives the empty plan. Raises PlanError for messages to this rank itself
    (a periodic wrap on one rank: the staged path handles those)."""
    if exchange is None or not exchange.sends and not exchange.recvs:
        return empty_plan()
    if exchange.copies:
        raise PlanError("an exchange with this rank itself")
    sflat = send_base.reshape(-1)
    rflat = recv_base.reshape(-1)
    s = [(q, _offset(b, send_base), b.size, tag) for q, tag, b in exchange.sends]
    r = [(q, _offset(b, recv_base), b.size, tag) for q, tag, b in exchange.recvs]
    kinds = {tags.kind_of(t) for *_, t in s + r}
    if len(kinds) != 1 or next(iter(kinds)) not in KINDS:
        raise PlanError(f"an exchange of several or unknown kinds {sorted(kinds)}")

    def table(rows):
        return np.array(rows, dtype=np.int64).reshape(-1, 4)
    return (table(s), table(r), sflat, rflat, np.int64(KINDS.index(kinds.pop())))


def empty_plan():
    z = np.zeros((0, 4), np.int64)
    return (z, z.copy(), np.zeros(0), np.zeros(0), np.int64(K_STAGES))


def new_counters():
    """(traffic (N_KINDS, 2) int64, seconds (1,) float64), zero."""
    return np.zeros((N_KINDS, 2), np.int64), np.zeros(1)


def add_counters(world_traffic, traffic, seconds):
    """Add the compiled counters to a comm.Traffic and zero them."""
    for k, name in enumerate(KINDS):
        if traffic[k, 0]:
            world_traffic.add(name, int(traffic[k, 0]), int(traffic[k, 1]))
    world_traffic.seconds += float(seconds[0])
    traffic[:] = 0
    seconds[0] = 0.0


@njit
def exchange(plan, traffic, seconds):
    """Run the plan's messages (receives posted first) and wait for all of them. Returns
    the first non-zero MPI status, or 0."""
    sends, recvs, sbuf, rbuf, kind = plan
    n = sends.shape[0] + recvs.shape[0]
    if n == 0:
        return 0
    t0 = nm.wtime()
    reqs = np.empty(n, dtype=RequestType)
    err = 0
    for m in range(recvs.shape[0]):
        q, lo, size, tag = recvs[m, 0], recvs[m, 1], recvs[m, 2], recvs[m, 3]
        st, req = nm.irecv(rbuf[lo:lo + size], q, tag)
        reqs[m] = req[0]
        if st != 0 and err == 0:
            err = st
    o = recvs.shape[0]
    for m in range(sends.shape[0]):
        q, lo, size, tag = sends[m, 0], sends[m, 1], sends[m, 2], sends[m, 3]
        st, req = nm.isend(sbuf[lo:lo + size], q, tag)
        reqs[o + m] = req[0]
        if st != 0 and err == 0:
            err = st
        traffic[kind, 0] += 1
        traffic[kind, 1] += 8 * size
    st = nm.waitall(reqs)
    if st != 0 and err == 0:
        err = st
    seconds[0] += nm.wtime() - t0
    return err


@njit
def min_reduce(values, out, op_min, traffic, seconds):
    """out <- element-wise minimum of ``values`` (float64) over all ranks (exact, order
    free); op_min: OP_MIN. Returns the MPI status."""
    t0 = nm.wtime()
    st = nm.allreduce(values, out, op_min)
    seconds[0] += nm.wtime() - t0
    traffic[K_REDUCTIONS, 0] += 1
    traffic[K_REDUCTIONS, 1] += 8 * values.shape[0]
    return st
