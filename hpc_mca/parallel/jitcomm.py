"""Compiled neighbour exchanges and reductions, for the compiled step on P ranks.

The staged path moves its fixed per-step messages with mpi4py persistent requests
(:class:`~hpc_mca.parallel.comm.PersistentExchange`) from Python. The compiled block on
several ranks (:mod:`hpc_mca.engine.rank_block`) moves the *same* buffers, with the same
tags, from nopython code (the MPI library's own C functions, called at their addresses),
so that K steps run in one call:

* :func:`plan_of` turns a persistent exchange into a *plan*, a tuple of arrays a compiled
  function can take: per message (peer rank, offset, size, tag) in the flat send or
  receive buffer, the two flat buffers and the traffic kind;
* :func:`exchange` posts the plan's receives and sends and waits for them;
* :func:`min_reduce` is the step's one element-wise global minimum, :func:`allreduce` any
  other element-wise reduction (the energies of a check step: a sum).

Both count what they send into ``traffic`` (int64 (N_KINDS, 2): messages, bytes, by the
kinds of :data:`KINDS`, the same kinds as :class:`~hpc_mca.parallel.comm.Traffic`) and the
wall seconds spent in them into ``seconds[0]`` (``MPI_Wtime``; the caller hands in
``seconds[slot:]`` to time each exchange of the step on its own, :data:`SLOTS`), so
summary.json's counts and its compute vs communication split stay what they are on the
staged path, and the compiled path also says where a rank waits.

Only ``COMM_WORLD`` is used, as by :class:`~hpc_mca.parallel.comm.World`.
"""
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

from hpc_mca.jit import njit
from hpc_mca.parallel import tags

KINDS = ("halo", "stages", "reductions")
K_HALO, K_STAGES, K_REDUCTIONS = 0, 1, 2
N_KINDS = len(KINDS)
# the time counters of the compiled block, one per exchange of the step (rank_block) and the
# step's reduction: the wait at each (load imbalance) and the transfers
SLOTS = ("kinematics", "velocities", "mean_stress", "stress", "forces", "halo", "reduction")
N_SLOTS = len(SLOTS)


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


# The MPI calls: the C functions of the MPI library that mpi4py loaded (MPI_Isend, MPI_Irecv,
# MPI_Waitall, MPI_Allreduce, MPI_Wtime), called from the cached compiled code through their
# addresses, handed in at run time with the handles of COMM_WORLD, MPI_DOUBLE and the two
# operations as one uint64 array (COMM, :func:`calls`). Addresses and handles differ from
# process to process, so nothing of them is compiled in: the block is cached on disk like the
# stages, and importing this module compiles nothing (numba cfuncs around numba-mpi, the
# earlier form, cost 1.5 s of compilation at every start of every rank). Handles are C ints (MPICH
# and its derivatives) or pointers (Open MPI, the standard ABI): both forms are compiled and
# COMM says which one this library uses. An array rather than function objects: numba's
# dispatcher types an array argument from a fast fingerprint.
C_ISEND, C_IRECV, C_WAITALL, C_ALLREDUCE, C_WTIME, C_COMM, C_DOUBLE = range(7)
OP_MIN, OP_SUM = 7, 8               # the operations: their slots in COMM
C_WIDE, C_STATUS = 9, 10            # handles are 8-byte (else C int); bytes of an MPI_Status
C_N = 11


class MPIABIError(PlanError):
    """The MPI library's handles are neither C ints nor pointers (not an ABI this knows):
    the stepper then takes the staged path (mpi4py), as for any exchange it cannot plan."""


def _library_calls():
    """COMM for the MPI library of this process (uint64 (C_N,), read-only)."""
    import ctypes
    from mpi4py import MPI
    lib = ctypes.CDLL(MPI.__file__)       # its symbol lookup reaches the MPI library it links
    sizes = {MPI._sizeof(t) for t in (MPI.Comm, MPI.Datatype, MPI.Op, MPI.Request)}
    if sizes not in ({4}, {8}):
        raise MPIABIError(f"MPI handles of {sorted(sizes)} bytes: the compiled exchanges "
                          "take C-int or pointer handles only")
    addr = [ctypes.cast(getattr(lib, f), ctypes.c_void_p).value
            for f in ("MPI_Isend", "MPI_Irecv", "MPI_Waitall", "MPI_Allreduce", "MPI_Wtime")]
    handles = [MPI._handleof(h) & 0xFFFFFFFFFFFFFFFF
               for h in (MPI.COMM_WORLD, MPI.DOUBLE, MPI.MIN, MPI.SUM)]
    out = np.array(addr + handles + [int(sizes == {8}), MPI._sizeof(MPI.Status)],
                   dtype=np.uint64)
    out.flags.writeable = False
    return out


_COMM = None


def calls():
    """COMM: the addresses of the MPI calls and the handles they take (uint64 (C_N,)), for
    the compiled block."""
    global _COMM
    if _COMM is None:
        _COMM = _library_calls()
    return _COMM


def _foreign_codegen(sig):
    """Code that calls the C function of signature ``sig`` at the address that is the
    first argument (uint64), each other argument cast to its type in ``sig``."""
    def codegen(context, builder, signature, llargs):
        fnty = ir.FunctionType(context.get_value_type(sig.return_type),
                               [context.get_value_type(t) for t in sig.args])
        fn = builder.inttoptr(llargs[0], fnty.as_pointer())
        cast = [context.cast(builder, v, t, want)
                for v, t, want in zip(llargs[1:], signature.args[1:], sig.args)]
        return builder.call(fn, cast)
    return codegen


def _foreign(ret, *argtypes):
    """An intrinsic ``call(addr, a0, ...)`` of the C function ret(*argtypes) at the address
    ``addr`` (numba's intrinsics take a fixed number of arguments: one form per arity)."""
    sig = ret(*argtypes)
    gen = _foreign_codegen(sig)
    n = len(argtypes)
    if n == 0:
        def typer(typingctx, addr):
            return ret(addr), gen
    elif n == 3:
        def typer(typingctx, addr, a0, a1, a2):
            return ret(addr, a0, a1, a2), gen
    elif n == 6:
        def typer(typingctx, addr, a0, a1, a2, a3, a4, a5):
            return ret(addr, a0, a1, a2, a3, a4, a5), gen
    elif n == 7:
        def typer(typingctx, addr, a0, a1, a2, a3, a4, a5, a6):
            return ret(addr, a0, a1, a2, a3, a4, a5, a6), gen
    else:
        raise TypeError(f"no call form of {n} arguments")
    return intrinsic(typer)


# pointers and counts; H: a handle (C int or pointer)
_P, _I = types.uintp, types.int32
_send_recv_c = _foreign(_I, _P, _I, _I, _I, _I, _I, _P)       # buf, n, type, peer, tag, comm, req
_send_recv_w = _foreign(_I, _P, _I, _P, _I, _I, _P, _P)
_waitall = _foreign(_I, _I, _P, _P)                           # n, requests, statuses
_allreduce_c = _foreign(_I, _P, _P, _I, _I, _I, _I)           # in, out, n, type, op, comm
_allreduce_w = _foreign(_I, _P, _P, _I, _P, _P, _P)
_wtime = _foreign(types.float64)


@njit(cache=True)
def _post(COMM, fn, buf, size, peer, tag, reqs, m):
    """MPI_Isend or MPI_Irecv (``fn``, a slot of COMM) of size float64 at address ``buf``
    with peer and tag; its request into reqs[m] (C-int or pointer form as COMM says)."""
    if COMM[C_WIDE]:
        return _send_recv_w(COMM[fn], buf, size, COMM[C_DOUBLE], peer, tag, COMM[C_COMM],
                            reqs.ctypes.data + 8 * m)
    return _send_recv_c(COMM[fn], buf, size, COMM[C_DOUBLE], peer, tag, COMM[C_COMM],
                        reqs.ctypes.data + 4 * m)


@njit(cache=True)
def exchange(plan, traffic, seconds, COMM):
    """Run the plan's messages (receives posted first) and wait for all of them; counts
    into traffic (N_KINDS, 2) and seconds[0] (a view at the exchange's slot). Returns the
    first non-zero MPI status, or 0. COMM: :func:`calls`."""
    sends, recvs, sbuf, rbuf, kind = plan
    n_s, n_r = sends.shape[0], recvs.shape[0]
    n = n_s + n_r
    if n == 0:
        return 0
    t0 = _wtime(COMM[C_WTIME])
    # room for n pointer requests (C-int requests take the first half); MPI_Status of
    # C_STATUS bytes each, 8-aligned
    reqs = np.zeros(n, np.int64)
    statuses = np.empty((n * COMM[C_STATUS] + 7) // 8, np.int64)
    err = 0
    for m in range(n_r):
        q, lo, size, tag = recvs[m, 0], recvs[m, 1], recvs[m, 2], recvs[m, 3]
        st = _post(COMM, C_IRECV, rbuf.ctypes.data + 8 * lo, size, q, tag, reqs, m)
        if st != 0 and err == 0:
            err = st
    for m in range(n_s):
        q, lo, size, tag = sends[m, 0], sends[m, 1], sends[m, 2], sends[m, 3]
        st = _post(COMM, C_ISEND, sbuf.ctypes.data + 8 * lo, size, q, tag, reqs, n_r + m)
        if st != 0 and err == 0:
            err = st
        traffic[kind, 0] += 1
        traffic[kind, 1] += 8 * size
    st = _waitall(COMM[C_WAITALL], n, reqs.ctypes.data, statuses.ctypes.data)
    if st != 0 and err == 0:
        err = st
    seconds[0] += _wtime(COMM[C_WTIME]) - t0
    return err


@njit(cache=True)
def allreduce(values, out, op, traffic, seconds, COMM):
    """out <- the element-wise reduction ``op`` (OP_MIN, OP_SUM) of ``values`` (float64
    (n,), contiguous) over all ranks, as MPI_Allreduce gives it; counts into traffic and
    seconds[0] as exchange. Returns the MPI status."""
    t0 = _wtime(COMM[C_WTIME])
    n = values.shape[0]
    if COMM[C_WIDE]:
        st = _allreduce_w(COMM[C_ALLREDUCE], values.ctypes.data, out.ctypes.data, n,
                          COMM[C_DOUBLE], COMM[op], COMM[C_COMM])
    else:
        st = _allreduce_c(COMM[C_ALLREDUCE], values.ctypes.data, out.ctypes.data, n,
                          COMM[C_DOUBLE], COMM[op], COMM[C_COMM])
    seconds[0] += _wtime(COMM[C_WTIME]) - t0
    traffic[K_REDUCTIONS, 0] += 1
    traffic[K_REDUCTIONS, 1] += 8 * n
    return st


@njit(cache=True)
def min_reduce(values, out, op_min, traffic, seconds, COMM):
    """out <- element-wise minimum of ``values`` (float64 (n,)) over all ranks (exact,
    order free); op_min: OP_MIN; counts into seconds[0] as exchange. Returns the MPI
    status."""
    return allreduce(values, out, op_min, traffic, seconds, COMM)
