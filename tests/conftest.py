import os
import sys

import pytest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

# The everyday tier is `pytest -m "not slow"` (under 90 s on a quiet 2-core machine with the
# kernels already compiled). Marked slow here, besides the tests marked by hand: every test
# that launches mpiexec (marker `mpi`), and the modules of long physics checks, whose tests
# each run whole wave or contact jobs (measured 2026-12-18: these modules take 3/4 of the
# serial tests' time).
SLOW_MODULES = {
    "test_coupling.py", "test_lamb_hybrid.py", "test_lamb_grid.py", "test_friction.py",
    "test_stability_map.py", "test_hex_coupling.py", "test_substeps.py",
    "test_grid_linear.py",
}
SLOW_TESTS = {
    "tests/test_analysis.py::test_analyze_friction_run",
    "tests/test_analysis.py::test_analyze_selection_and_bad_selection",
    "tests/test_plot.py::test_cli_plot",
    "tests/test_plot.py::test_plot_run_lamb",
}


EXTENDED = os.environ.get("HPC_MCA_EXTENDED", "") not in ("", "0")


def pytest_collection_modifyitems(config, items):
    slow = pytest.mark.slow
    skip_extended = pytest.mark.skip(
        reason="extended verification (long runs); run with HPC_MCA_EXTENDED=1 pytest -m extended")
    for item in items:
        if item.get_closest_marker("extended") and not EXTENDED:
            item.add_marker(skip_extended)
        name = os.path.basename(str(item.fspath))
        base_id = item.nodeid.split("[")[0]
        if (item.get_closest_marker("mpi") or name in SLOW_MODULES
                or base_id in SLOW_TESTS):
            item.add_marker(slow)
