"""The launcher trap (hpc_mca/parallel/launcher.py): fake launcher environments, and real
launches through the venv's mpiexec and as independent processes."""
import os
import subprocess
import sys

import pytest

from helpers import MPI_TIMEOUT, ROOT, mpiexec
from hpc_mca.parallel.launcher import (detect_launch, launched_rank, launcher_mismatch,
                                       own_launcher, own_mpiexec, rank_count_problem,
                                       resume_command)

VENV_MPIEXEC = os.path.join(os.path.dirname(sys.executable), "mpiexec")

# What the launchers put into the environment of each process they start (rank 1 of 4).
OPEN_MPI = {"OMPI_COMM_WORLD_SIZE": "4", "OMPI_COMM_WORLD_RANK": "1",
            "OMPI_COMM_WORLD_LOCAL_RANK": "1", "PMIX_RANK": "1", "PMIX_NAMESPACE": "prterun-x"}
HYDRA = {"PMI_SIZE": "4", "PMI_RANK": "1", "PMI_FD": "9", "MPI_LOCALNRANKS": "4"}
SRUN_PMIX = {"SLURM_JOB_ID": "77", "SLURM_NTASKS": "4", "SLURM_STEP_NUM_TASKS": "4",
             "SLURM_PROCID": "1", "PMIX_RANK": "1", "PMIX_NAMESPACE": "slurm.pmix.77.0"}
SRUN_PMI2 = dict(SRUN_PMIX, PMI_SIZE="4", PMI_RANK="1", PMI_FD="5")
del SRUN_PMI2["PMIX_RANK"], SRUN_PMI2["PMIX_NAMESPACE"]
# a Slurm batch shell: the allocation's task count, but one process (no srun step)
SLURM_BATCH = {"SLURM_JOB_ID": "77", "SLURM_NTASKS": "4", "SLURM_PROCID": "0"}
PBS_JOB = {"PBS_JOBID": "12.server", "PBS_NODEFILE": "/var/spool/pbs/aux/12.server",
           "PBS_NP": "4"}


@pytest.mark.parametrize("env,source", [(OPEN_MPI, "OMPI_COMM_WORLD_SIZE"),
                                        (HYDRA, "PMI_SIZE"),
                                        (SRUN_PMIX, "SLURM_STEP_NUM_TASKS"),
                                        (SRUN_PMI2, "PMI_SIZE")])
def test_started_processes_are_recognised(env, source):
    launch = detect_launch(env)
    assert (launch.processes, launch.rank, launch.source) == (4, 1, source)
    assert launched_rank(env) == 1


@pytest.mark.parametrize("env", [{}, SLURM_BATCH, PBS_JOB, {"PATH": "/usr/bin"}])
def test_one_process_is_no_launch(env):
    # a batch shell, a plain terminal: one process, however many tasks were allocated
    assert detect_launch(env).processes is None
    assert launcher_mismatch(1, env) is None
    assert launched_rank(env) == 0


def test_open_mpi_mpirun_with_the_wheel_names_the_venv_mpiexec():
    msg = launcher_mismatch(1, OPEN_MPI, executable=sys.executable)
    assert msg is not None and "\n" not in msg
    assert "started 4 processes (OMPI_COMM_WORLD_SIZE=4)" in msg
    assert "4 independent copies" in msg
    assert f"{VENV_MPIEXEC} -n 4" in msg


def test_srun_with_the_wrong_pmi_names_srun_pmi2():
    msg = launcher_mismatch(1, SRUN_PMIX, executable=sys.executable)
    assert "started 4 processes (SLURM_STEP_NUM_TASKS=4)" in msg
    assert "srun --mpi=pmi2 -n 4" in msg and f"{VENV_MPIEXEC} -n 4" in msg


@pytest.mark.parametrize("env", [OPEN_MPI, HYDRA, SRUN_PMIX, SRUN_PMI2])
def test_several_ranks_are_no_mismatch(env):
    # MPI sees the ranks the launcher started: all is well
    assert launcher_mismatch(4, env) is None
    assert rank_count_problem(4, 4, env) is None


def test_a_one_process_launch_is_no_mismatch():
    assert launcher_mismatch(1, dict(HYDRA, PMI_SIZE="1", PMI_RANK="0")) is None
    assert launcher_mismatch(1, dict(OPEN_MPI, OMPI_COMM_WORLD_SIZE="1")) is None


def test_rank_count_against_the_batch_system():
    # the trap is named when it is the cause, a plain count mismatch otherwise
    assert "independent copies" in rank_count_problem(1, 4, SRUN_PMIX)
    msg = rank_count_problem(2, 4, {})
    assert msg == ("MPI sees 2 rank(s) but the batch system asked for 4 tasks; "
                   "check the launcher and its task count")
    assert rank_count_problem(1, None, {}) is None


def test_own_launcher_and_resume_command():
    assert own_mpiexec(sys.executable) == VENV_MPIEXEC
    assert own_mpiexec("/nonexistent/bin/python3") == "mpiexec"
    assert own_launcher({}, sys.executable) == VENV_MPIEXEC
    assert own_launcher(SLURM_BATCH, sys.executable) == "srun --mpi=pmi2"
    hpc = os.path.join(os.path.dirname(sys.executable), "hpc-mca")
    line = resume_command(2, "jobs/my job.toml", "out", {}, sys.executable)
    assert line == (f"{VENV_MPIEXEC} -n 2 {hpc} run 'jobs/my job.toml' --out out "
                    "--restart latest")
    assert resume_command(1, "j.toml", "o", {}, sys.executable) == \
        f"{hpc} run j.toml --out o --restart latest"
    assert resume_command(4, "j.toml", "o", SLURM_BATCH, sys.executable).startswith(
        "srun --mpi=pmi2 -n 4 ")


def _check(cmd, env_extra=None):
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("PMI_", "PMIX_", "OMPI_", "SLURM_", "PBS_"))}
    env.update(PYTHONPATH=ROOT, **(env_extra or {}))
    return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=MPI_TIMEOUT)


@pytest.mark.mpi
def test_venv_mpiexec_gives_one_world():
    # the real thing: the venv's mpiexec -n 2 starts one 2-rank world, no message
    res = _check([mpiexec(), "-n", "2", sys.executable, "-m", "hpc_mca.parallel.launcher",
                  "--expect", "2"])
    assert res.returncode == 0, res.stdout + res.stderr
    assert res.stdout.startswith("hpc_mca: MPI sees 2 rank(s) (") and res.stderr == ""


@pytest.mark.mpi
def test_independent_processes_are_refused_once():
    # two processes started without a PMI the wheel understands (what Open MPI's mpirun
    # does to it): each initialises a 1-rank world; exit 2, one line from the first one
    env = {"OMPI_COMM_WORLD_SIZE": "2"}
    procs = [subprocess.Popen([sys.executable, "-m", "hpc_mca.parallel.launcher", "--expect",
                               "2"], env=dict(os.environ, PYTHONPATH=ROOT,
                                              OMPI_COMM_WORLD_RANK=str(r), **env),
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for r in range(2)]
    results = [p.communicate(timeout=MPI_TIMEOUT) + (p.returncode,) for p in procs]
    assert [rc for _, _, rc in results] == [2, 2], results
    errors = [e for _, e, _ in results if e]
    assert len(errors) == 1 and errors[0].startswith("error: the launcher started 2 "
                                                     "processes"), results
    assert len(errors[0].strip().splitlines()) == 1


def test_print_own_mpiexec_without_mpi():
    res = _check([sys.executable, "-m", "hpc_mca.parallel.launcher", "--mpiexec"])
    assert res.returncode == 0 and res.stdout.strip() == VENV_MPIEXEC, res.stderr
