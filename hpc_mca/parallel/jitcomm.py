"""Compiled neighbour exchanges and reductions (numba-mpi), for the compiled step on P ranks.

The staged path moves its fixed per-step messages with mpi4py persistent requests
(:class:`~hpc_mca.parallel.comm.PersistentExchange`) from Python. The compiled block on
several ranks (:mod:`hpc_mca.engine.rank_block`) moves the *same* buffers, with the same
tags, from nopython code through numba-mpi, so that K steps run in one call:

* :func:`plan_of` turns a persistent exchange into a *plan*, a tuple of arrays a compiled
  function can take: per message (peer rank, offset, size, tag) in the flat send or
  receive buffer, the two flat buffers and the traffic kind;
* :func:`exchange` posts the plan's receives and sends and waits for them;
* :func:`min_reduce` is the step's one element-wise global minimum, :func:`allreduce` any
  other element-wise reduction (the energies of a check step: a sum).

Both count what they send into ``traffic`` (int64 (N_KINDS, 2): messages, bytes, by the
kinds of :data:`KINDS`, the same kinds as :class:`~hpc_mca.parallel.comm.Traffic`) and the
wall seconds spent in them into ``seconds[0]`` (numba-mpi's ``wtime``; the caller hands in
``seconds[slot:]`` to time each exchange of the step on its own, :data:`SLOTS`), so
summary.json's counts and its compute vs communication split stay what they are on the
staged path, and the compiled path also says where a rank waits.

Only ``COMM_WORLD`` is used, as by :class:`~hpc_mca.parallel.comm.World`.
"""
import numba_mpi as nm
import numpy as np
from llvmlite import ir
from numba import carray, cfunc, njit, types
from numba.extending import intrinsic
from numba_mpi.common import RequestType
from numba_mpi.utils import _address_as_void_pointer as _void_ptr

from hpc_mca.parallel import tags

KINDS = ("halo", "stages", "reductions")
K_HALO, K_STAGES, K_REDUCTIONS = 0, 1, 2
N_KINDS = len(KINDS)
# the time counters of the compiled block, one per exchange of the step (rank_block) and the
# step's reduction: the wait at each (load imbalance) and the transfers
SLOTS = ("kinematics", "velocities", "mean_stress", "stress", "forces", "halo", "reduction")
N_SLOTS = len(SLOTS)
OP_MIN = int(nm.Operator.MIN)       # the MPI_Op handles (passed in: not cached)
OP_SUM = int(nm.Operator.SUM)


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
    """(traffic (N_KINDS, 2) int64, seconds (N_SLOTS,) float64), zero."""
    return np.zeros((N_KINDS, 2), np.int64), np.zeros(N_SLOTS)


def add_counters(world_traffic, traffic, seconds, by_slot=None):
    """Add the compiled counters to a comm.Traffic (and the seconds of each slot to the
    (N_SLOTS,) array ``by_slot``, if given) and zero them."""
    for k, name in enumerate(KINDS):
        if traffic[k, 0]:
            world_traffic.add(name, int(traffic[k, 0]), int(traffic[k, 1]))
    world_traffic.seconds += float(seconds.sum())
    if by_slot is not None:
        by_slot += seconds
    traffic[:] = 0
    seconds[:] = 0.0


# The MPI calls are C callbacks (numba cfunc, compiled when this module is imported: about a
# second) that the cached compiled code calls through their addresses, handed in at run time
# as a uint64 array (COMM, :func:`calls`). numba-mpi binds MPI through ctypes pointers, which
# numba cannot write to its cache: a block calling numba-mpi directly would be recompiled,
# with every stage it calls, at the start of every run (minutes); through the addresses the
# block is cached like the others. An array, not the cfunc objects themselves (numba's
# first-class functions): numba's dispatcher types an array argument from a fast fingerprint,
# a function object in Python (~0.5 ms at every call of the block).
_EXCHANGE_SIG = types.int32(types.uintp, types.int64, types.uintp, types.int64, types.uintp,
                            types.uintp, types.uintp, types.int64, types.uintp)
_REDUCE_SIG = types.int32(types.uintp, types.uintp, types.int64, types.int64, types.uintp,
                          types.uintp)          # values, out, n, op, traffic, seconds


@cfunc(_EXCHANGE_SIG)
def _c_exchange(s_tab, n_s, r_tab, n_r, sbuf, rbuf, traffic, kind, seconds):
    """Post the receives, then the sends of an exchange; wait for all (see exchange)."""
    n = n_s + n_r
    if n == 0:
        return 0
    t0 = nm.wtime()
    sends = carray(_void_ptr(s_tab), (n_s, 4), np.int64)
    recvs = carray(_void_ptr(r_tab), (n_r, 4), np.int64)
    cnt = carray(_void_ptr(traffic), (N_KINDS, 2), np.int64)
    sec = carray(_void_ptr(seconds), (1,), np.float64)
    reqs = np.empty(n, dtype=RequestType)
    err = 0
    for m in range(n_r):
        q, lo, size, tag = recvs[m, 0], recvs[m, 1], recvs[m, 2], recvs[m, 3]
        r = carray(_void_ptr(rbuf + 8 * lo), (size,), np.float64)
        st, req = nm.irecv(r, q, tag)
        reqs[m] = req[0]
        if st != 0 and err == 0:
            err = st
    for m in range(n_s):
        q, lo, size, tag = sends[m, 0], sends[m, 1], sends[m, 2], sends[m, 3]
        b = carray(_void_ptr(sbuf + 8 * lo), (size,), np.float64)
        st, req = nm.isend(b, q, tag)
        reqs[n_r + m] = req[0]
        if st != 0 and err == 0:
            err = st
        cnt[kind, 0] += 1
        cnt[kind, 1] += 8 * size
    st = nm.waitall(reqs)
    if st != 0 and err == 0:
        err = st
    sec[0] += nm.wtime() - t0
    return err


@cfunc(_REDUCE_SIG)
def _c_allreduce(values, out, n, op, traffic, seconds):
    """out[:n] <- the element-wise reduction ``op`` over all ranks of values[:n] (see
    allreduce)."""
    t0 = nm.wtime()
    v = carray(_void_ptr(values), (n,), np.float64)
    o = carray(_void_ptr(out), (n,), np.float64)
    cnt = carray(_void_ptr(traffic), (N_KINDS, 2), np.int64)
    sec = carray(_void_ptr(seconds), (1,), np.float64)
    st = nm.allreduce(v, o, op)
    sec[0] += nm.wtime() - t0
    cnt[K_REDUCTIONS, 0] += 1
    cnt[K_REDUCTIONS, 1] += 8 * n
    return st


_COMM = np.array([_c_exchange.address, _c_allreduce.address], dtype=np.uint64)
_COMM.flags.writeable = False


def calls():
    """COMM: the addresses of the exchange and reduction callbacks (uint64 (2,)), for the
    compiled block."""
    return _COMM


def _c_call_codegen(sig):
    """Code that calls the C function of signature ``sig`` at the address that is the
    first argument (uint64), with the others cast to the signature's types."""
    def codegen(context, builder, signature, llargs):
        fnty = ir.FunctionType(context.get_value_type(sig.return_type),
                               [context.get_value_type(t) for t in sig.args])
        fn = builder.inttoptr(llargs[0], fnty.as_pointer())
        cast = [context.cast(builder, v, t, want)
                for v, t, want in zip(llargs[1:], signature.args[1:], sig.args)]
        return builder.call(fn, cast)
    return codegen


@intrinsic
def _call_exchange(typingctx, addr, a0, a1, a2, a3, a4, a5, a6, a7, a8):
    """_c_exchange at the address ``addr`` (the arguments as its signature)."""
    return (types.int32(addr, a0, a1, a2, a3, a4, a5, a6, a7, a8),
            _c_call_codegen(_EXCHANGE_SIG))


@intrinsic
def _call_allreduce(typingctx, addr, a0, a1, a2, a3, a4, a5):
    """_c_allreduce at the address ``addr`` (the arguments as its signature)."""
    return types.int32(addr, a0, a1, a2, a3, a4, a5), _c_call_codegen(_REDUCE_SIG)


@njit(cache=True)
def exchange(plan, traffic, seconds, COMM):
    """Run the plan's messages (receives posted first) and wait for all of them; counts
    into traffic (N_KINDS, 2) and seconds[0] (a view at the exchange's slot). Returns the first non-zero MPI status, or
    0. COMM: :func:`calls`."""
    sends, recvs, sbuf, rbuf, kind = plan
    if sends.shape[0] + recvs.shape[0] == 0:
        return 0
    return _call_exchange(COMM[0], sends.ctypes.data, sends.shape[0], recvs.ctypes.data,
                          recvs.shape[0], sbuf.ctypes.data, rbuf.ctypes.data,
                          traffic.ctypes.data, kind, seconds.ctypes.data)


@njit(cache=True)
def allreduce(values, out, op, traffic, seconds, COMM):
    """out <- the element-wise reduction ``op`` (OP_MIN, OP_SUM) of ``values`` (float64
    (n,)) over all ranks, as MPI_Allreduce gives it; counts into traffic and seconds[0] as
    exchange. Returns the MPI status."""
    return _call_allreduce(COMM[1], values.ctypes.data, out.ctypes.data, values.shape[0],
                           op, traffic.ctypes.data, seconds.ctypes.data)


@njit(cache=True)
def min_reduce(values, out, op_min, traffic, seconds, COMM):
    """out <- element-wise minimum of ``values`` (float64 (n,)) over all ranks (exact,
    order free); op_min: OP_MIN; counts into seconds[0] as exchange. Returns the MPI
    status."""
    return allreduce(values, out, op_min, traffic, seconds, COMM)
