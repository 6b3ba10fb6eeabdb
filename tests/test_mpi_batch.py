"""The test-suite's own launch saver (tests/mpi_batch.py, helpers.run_cli_batch): several
command lines in one mpiexec launch, each with its own exit code and output."""
import pytest

from helpers import ROOT, run_cli_batch
from mpi_batch import MARKER

pytestmark = pytest.mark.mpi


def test_each_command_gets_its_exit_code_and_its_output(tmp_path):
    # a refused job between two good ones: its one-line error is its own, and the commands
    # after it still run (a batch must not hide a failure, nor stop at it). One rank: `check`
    # prints on every rank, and the lines of ranks other than 0 reach the launcher's output
    # in no fixed order relative to rank 0's markers (see helpers.run_cli_batch)
    good = f"{ROOT}/jobs/lamb_grid.toml"
    bad = f"{ROOT}/tests/bad_jobs/06_negative_density.toml"
    res = run_cli_batch([["check", "--no-calibrate", good], ["check", "--no-calibrate", bad],
                         ["check", "--no-calibrate", good]], ranks=1, cwd=tmp_path)
    assert [r.returncode for r in res] == [0, 2, 0], [r.stderr for r in res]
    assert "error:" in res[1].stderr and "density" in res[1].stderr
    assert "error:" not in res[0].stderr + res[2].stderr
    assert res[0].stdout.strip() and res[0].stdout == res[2].stdout
    assert not any(MARKER in r.stdout + r.stderr for r in res)   # markers split, not kept
