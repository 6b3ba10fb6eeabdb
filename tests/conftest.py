import os
import resource
import subprocess
import sys
import time

import pytest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

# Test tiers (README, "Tests"; .ci/run runs the last two, one after the other; times on 2
# cores with the kernels compiled, a fresh clone compiles them first):
#   pytest -n auto -m "not slow"   everyday work: no mpiexec launch, no long run (< 90 s)
#   pytest -n auto -m "not long"   the README's command, what checks an install: the above
#                                  plus the MPI launches (bitwise on 1, 2, 3 ranks, restart,
#                                  signals) and the short physics checks (< 5 min)
#   pytest -n auto -m long         the long verification runs: whole wave and contact jobs
#                                  and the fault-injection chains (every long test is slow)
# `extended` tests (skipped unless HPC_MCA_EXTENDED=1) are long too.
#
# Marked slow here, besides the tests marked by hand: every long test, every test that
# launches mpiexec (marker `mpi`), two modules of short wave runs and single tests.
SLOW_MODULES = {"test_lamb_grid.py", "test_grid_linear.py"}
SLOW_TESTS = {
    "tests/test_plot.py::test_cli_plot",
    "tests/test_plot.py::test_plot_run_lamb",
}
# Marked long (and slow): the modules whose tests are long runs, and single long tests
# (node ids without parameters: every parametrisation). CPU s measured 2026-12-18 with the
# kernels compiled (docs/performance.md#test-suite-time), load 4-18.
LONG_MODULES = {
    "test_lamb_hybrid.py",       # Lamb's problem across the joint, 2-rank runs: 485 CPU s
    "test_coupling.py",          # the plane-wave matrix, ~60 wave runs in one process: 323
    "test_friction.py",          # the friction scene, 6000 steps on 2 ranks and more: 108
    "test_compiled_ranks.py",    # compiled against staged path, 12 launches of 2-3 ranks: 149
    "test_faults.py",            # chains of killed and restarted 2-rank runs: 61
    "test_stability_map.py",     # bisected Courant limits of the joints: 49
    "test_substeps.py",          # the previous sub-stepping scheme taken apart: 38
    "test_hex_coupling.py",      # the hex_y joint's plane waves (the matrix's vertical row): 105
    "test_grid_handover.py",     # column hand-over at strip edges, 3 launches: 33 (the
                                 # bitwise sliding block of test_mpi.py hands over columns too)
    "test_strip_memory.py",      # tracemalloc peaks of the set-up on 1, 2 and 3 ranks: 20
}
LONG_TESTS = {
    "tests/test_mca_mpi.py::test_lamb_mca_arrivals_within_2_percent",   # 120 000 automata: 35
    "tests/test_analysis.py::test_analyze_friction_run",                # with the next: 33
    "tests/test_analysis.py::test_analyze_selection_and_bad_selection",
    "tests/test_rebalance.py::test_drifting_block_is_recut_and_stays_bitwise",       # 25
    "tests/test_sizes.py::test_memory_estimate_against_measured_peak",               # 5
    # fault injection (as test_faults.py): 52; restart and SIGTERM stay in the README's command
    "tests/test_restart.py::test_sigkill_of_one_rank_then_restart",
    "tests/test_restart.py::test_sigkill_during_checkpoint_write",
}


def pytest_configure(config):
    if not getattr(config.option, "numprocesses", None) or hasattr(config, "workerinput"):
        return
    # with xdist (-n N), in the controlling process: unless --dist was given, each worker
    # takes whole test files (a module fixture runs once, not once per worker), in the
    # order _order_by_file_cost gives them (xdist would sort them by number of tests); set
    # here, not in pyproject's addopts, so that a venv without xdist still runs the suite
    if not any(a.startswith(("--dist", "-d")) for a in config.invocation_params.args):
        config.option.dist = "loadfile"
        config.option.loadscopereorder = False
    # and a line per finished test file (pytest's own progress lines are per file only
    # without xdist)
    from file_progress import FileProgress
    config.pluginmanager.register(FileProgress(config), "hpc_mca_file_progress")


# CPU seconds per test file (every test of the file that runs without HPC_MCA_EXTENDED),
# measured with HPC_MCA_TEST_PROFILE (see below) on 2026-12-18: the whole suite under `-n 2`
# at load 7-24, then the not-slow tier under `-n 2` and the slow tests file by file at load
# 4-18 (the larger figure kept; docs/performance.md#test-suite-time). Used only to ORDER the
# files when xdist runs them (one file per worker at a time: --dist loadfile), in every
# tier: the costliest first, so that no long file starts last while the other worker
# idles. A file not listed (new) or a stale figure changes the order, never what runs.
FILE_CPU_S = {
    "tests/test_lamb_hybrid.py": 485,
    "tests/test_coupling.py": 373,            # + the vertical square joint at N = 2, 3 (~50)
    "tests/test_compiled_ranks.py": 147,
    "tests/test_restart.py": 147,
    "tests/test_friction.py": 106,
    "tests/test_mca_mpi.py": 95,
    "tests/test_faults.py": 60,
    "tests/test_mpi.py": 49,
    "tests/test_stability_map.py": 47,
    "tests/test_analysis.py": 45,
    "tests/test_batch_scripts.py": 37,
    "tests/test_substeps.py": 36,
    "tests/test_config_fuzz.py": 34,
    "tests/test_grid_handover.py": 32,
    "tests/test_hex_coupling.py": 105,        # + hex_y vertical at N = 2 (~78)
    "tests/test_sizes.py": 26,
    "tests/test_rebalance.py": 25,
    "tests/test_strip_memory.py": 18,
    "tests/mca/test_mca_pair_damping.py": 16,
    "tests/test_cli.py": 14,
    "tests/test_grid_linear.py": 12,
    "tests/test_interface_band.py": 11,
    "tests/test_plot.py": 11,
    "tests/test_grid_kernels_bitwise.py": 9,
    "tests/test_checkpoint_io.py": 6,
    "tests/test_hex_waves.py": 6,
    "tests/test_qfl_distributed.py": 5,
    "tests/test_absorbers.py": 4,
    "tests/test_compat.py": 4,
    "tests/test_grid_stability.py": 4,
    "tests/test_lamb_analytic.py": 4,
    "tests/test_lamb_grid.py": 4,
    "tests/test_strip_builder.py": 4,
    "tests/test_ridge.py": 3,
    "tests/mca/test_mca_waves.py": 2,
    "tests/test_config.py": 2,
    "tests/mca/test_mca_contact.py": 1,
    "tests/mca/test_mca_energy.py": 1,
    "tests/mca/test_mca_fracture.py": 1,
    "tests/mca/test_mca_kernels_reference.py": 1,
    "tests/mca/test_mca_patch.py": 1,
    "tests/test_grid_waves.py": 1,
    "tests/test_launcher.py": 1,
    "tests/test_mpi_batch.py": 1,
    "tests/test_preflight.py": 1,
    "tests/test_sensor_format.py": 1,
    "tests/mca/test_mca_determinism.py": 0,
    "tests/test_cli_suggest.py": 0,
    "tests/test_grid_kernels.py": 0,
    "tests/test_grid_plasticity.py": 0,
    "tests/test_handover_flag.py": 0,
    "tests/test_paraview.py": 0,
    "tests/test_sensor_time.py": 0,
    "tests/test_tiers.py": 0,
}


def _order_by_file_cost(config, items):
    """Under xdist, the items sorted by their file's FILE_CPU_S, costliest first (stable:
    a file's tests stay together and in order). A file not in the table counts 50 s if
    any of its tests is marked slow, else 5 s."""
    if not hasattr(config, "workerinput"):
        return
    file_of = lambda item: item.nodeid.split("::")[0]
    has_slow = {file_of(i) for i in items if i.get_closest_marker("slow")}
    cost = {f: FILE_CPU_S.get(f, 50.0 if f in has_slow else 5.0) for f in map(file_of, items)}
    items.sort(key=lambda item: -cost[file_of(item)])


EXTENDED = os.environ.get("HPC_MCA_EXTENDED", "") not in ("", "0")


def tier_marks(nodeid, marks):
    """The tier markers ("long", "slow") a test of id `nodeid` ("tests/FILE.py::NAME[PARAMS]")
    that carries the markers named in `marks` (a set) gets here (none it carries already):
    long for the extended tests, LONG_MODULES and LONG_TESTS; slow for every long test,
    every mpi test, SLOW_MODULES and SLOW_TESTS."""
    name = os.path.basename(nodeid.split("::")[0])
    base_id = nodeid.split("[")[0]
    add = []
    if "long" not in marks and ("extended" in marks or name in LONG_MODULES
                                or base_id in LONG_TESTS):
        add.append("long")
    if "slow" not in marks and (add or marks & {"long", "mpi"} or name in SLOW_MODULES
                                or base_id in SLOW_TESTS):
        add.append("slow")
    return add


def pytest_collection_modifyitems(config, items):
    skip_extended = pytest.mark.skip(
        reason="extended verification (long runs); run with HPC_MCA_EXTENDED=1 pytest -m extended")
    for item in items:
        marks = {m.name for m in item.iter_markers()}
        if "extended" in marks and not EXTENDED:
            item.add_marker(skip_extended)
        for mark in tier_marks(item.nodeid, marks):
            item.add_marker(getattr(pytest.mark, mark))
    _order_by_file_cost(config, items)


# --- where the time goes (opt-in): HPC_MCA_TEST_PROFILE=FILE appends to FILE one JSON line per
# test: its wall seconds, its CPU seconds in this process and in the subprocesses it waited
# for (mpiexec and its ranks included: RUSAGE_CHILDREN counts every waited-for descendant),
# how many subprocesses it launched and the 1-min load average at its start. CPU seconds rank
# the tests fairly on a loaded machine, where wall seconds do not. Written line by line, so
# an interrupted run keeps what it measured; with xdist every worker appends to the same
# file. `python tests/profile_report.py FILE` groups the lines by test file.
PROFILE = os.environ.get("HPC_MCA_TEST_PROFILE", "")


def _cpu_seconds(who):
    r = resource.getrusage(who)
    return r.ru_utime + r.ru_stime


if PROFILE:
    _launches = [0]
    _popen_init = subprocess.Popen.__init__

    def _counting_popen_init(self, *args, **kwargs):
        _launches[0] += 1
        _popen_init(self, *args, **kwargs)

    subprocess.Popen.__init__ = _counting_popen_init

    @pytest.hookimpl(hookwrapper=True)
    def pytest_runtest_protocol(item, nextitem):
        import json

        start = (time.perf_counter(), _cpu_seconds(resource.RUSAGE_SELF),
                 _cpu_seconds(resource.RUSAGE_CHILDREN), _launches[0], os.getloadavg()[0])
        yield
        row = {"nodeid": item.nodeid,
               "wall_s": time.perf_counter() - start[0],
               "cpu_self_s": _cpu_seconds(resource.RUSAGE_SELF) - start[1],
               "cpu_children_s": _cpu_seconds(resource.RUSAGE_CHILDREN) - start[2],
               "launches": _launches[0] - start[3],
               "load_1min": start[4],
               "worker": os.environ.get("PYTEST_XDIST_WORKER", "")}
        with open(PROFILE, "a") as f:              # one short write: lines stay whole
            f.write(json.dumps(row) + "\n")
