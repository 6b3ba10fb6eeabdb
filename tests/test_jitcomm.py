"""The compiled MPI calls (hpc_mca.parallel.jitcomm) in one process: the MPI library's own
functions called at their addresses move the data and reduce it as MPI says, and an MPI
whose handles they cannot take is a PlanError (the stepper then takes the staged path).
Exact: data moved or reduced on one rank is the data itself, no tolerance."""
import numpy as np
import pytest

from hpc_mca.parallel import jitcomm as J


def test_calls_hold_addresses_and_handles():
    comm = J.calls()
    assert comm.dtype == np.uint64 and comm.shape == (J.C_N,)
    assert not comm.flags.writeable
    assert all(comm[k] != 0 for k in (J.C_ISEND, J.C_IRECV, J.C_WAITALL, J.C_ALLREDUCE,
                                      J.C_WTIME))
    assert comm[J.C_WIDE] in (0, 1) and comm[J.C_STATUS] > 0


def test_messages_to_this_rank_arrive_through_the_compiled_calls():
    from mpi4py import MPI

    me = MPI.COMM_WORLD.rank
    send = np.arange(10.0) + 0.25
    recv = np.full(10, np.nan)
    # two messages of 4 and 6 float64 at offsets 0 and 4, to this rank itself, tags 7 and 8
    # (plan_of refuses such plans for the stepper; the compiled exchange carries them)
    sends = np.array([[me, 0, 4, 7], [me, 4, 6, 8]], np.int64)
    recvs = np.array([[me, 0, 4, 7], [me, 4, 6, 8]], np.int64)
    traffic, seconds = J.new_counters()
    st = J.exchange((sends, recvs, send, recv, np.int64(J.K_STAGES)), traffic, seconds,
                    J.calls())
    assert st == 0
    assert np.array_equal(recv, send)
    assert traffic[J.K_STAGES].tolist() == [2, 80]
    assert seconds[0] >= 0.0


def test_reductions_over_one_rank_are_the_values():
    vals = np.array([1.5, -2.0, 3.25])
    traffic, seconds = J.new_counters()
    for op in (J.OP_MIN, J.OP_SUM):
        out = np.zeros(3)
        assert J.allreduce(vals, out, op, traffic, seconds, J.calls()) == 0
        assert np.array_equal(out, vals)
    assert traffic[J.K_REDUCTIONS].tolist() == [2, 48]


def test_unknown_handle_sizes_are_a_plan_error(monkeypatch):
    from mpi4py import MPI

    real = MPI._sizeof
    monkeypatch.setattr(MPI, "_sizeof", lambda t: 2 if t is MPI.Op else real(t))
    with pytest.raises(J.PlanError, match="handles"):
        J._library_calls()
