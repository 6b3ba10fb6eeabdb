"""Checkpoint / restart: bitwise continuation, any rank count, faults, signals, wall time."""
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from helpers import ROOT, mpiexec, run_cli
from test_mpi import SLIDE

pytestmark = pytest.mark.mpi

N = 600          # steps of the first segment; the sliding block crosses strips meanwhile


def _job(tmp_path, every=200, steps=10 ** 6, extra=""):
    text = SLIDE.format(steps=steps) + f"""
[checkpoint]
every_steps = {every}
keep = 2
""" + extra
    path = tmp_path / "job.toml"
    path.write_text(text)
    return path


def _run(tmp_path, job, out, ranks, *args, env=None, expect=0):
    res = run_cli(["run", str(job), "--out", str(tmp_path / out), *args], ranks=ranks,
                  cwd=tmp_path) if env is None else _run_env(tmp_path, job, out, ranks, env,
                                                               *args)
    assert res.returncode == expect, res.stdout + res.stderr
    return res


def _run_env(tmp_path, job, out, ranks, env, *args):
    cmd = [mpiexec(), "-n", str(ranks), sys.executable, "-m", "hpc_mca", "run", str(job),
           "--out", str(tmp_path / out), *args]
    full = dict(os.environ, PYTHONPATH=ROOT, **env)
    return subprocess.run(cmd, cwd=tmp_path, env=full, capture_output=True, text=True,
                          timeout=300)


def _state(path):
    return np.load(path)


def _same_state(a, b):
    for k in a.files:
        assert np.array_equal(a[k], b[k]), k


def _same_sensors(d1, d2):
    import xarray as xr
    with xr.open_dataset(d1 / "sensors.nc") as a, xr.open_dataset(d2 / "sensors.nc") as b:
        assert a.sizes["time"] == b.sizes["time"]
        assert np.array_equal(a.time.values, b.time.values)
        assert np.array_equal(a.step.values, b.step.values)
        for v in ("vx", "vy", "stress_intensity", "pressure"):
            assert np.array_equal(a[v].values, b[v].values), v


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """Uninterrupted run of 2N steps on one rank."""
    tmp = tmp_path_factory.mktemp("ref")
    job = _job(tmp, every=10 ** 6)
    _run(tmp, job, "ref", 1, "--steps", str(2 * N), "--dump-state", str(tmp / "ref.npz"))
    return tmp


@pytest.mark.parametrize("ranks", [1, 2])
def test_restart_continues_bitwise(tmp_path, reference, ranks):
    job = _job(tmp_path)
    _run(tmp_path, job, "run", ranks, "--steps", str(N))
    assert (tmp_path / "run" / "checkpoints").is_dir()
    _run(tmp_path, job, "run", ranks, "--steps", str(2 * N), "--restart", "latest",
         "--dump-state", str(tmp_path / "st.npz"))
    _same_state(_state(reference / "ref.npz"), _state(tmp_path / "st.npz"))
    _same_sensors(reference / "ref", tmp_path / "run")


def test_checkpoint_from_3_ranks_restarts_on_2_and_1(tmp_path, reference):
    job = _job(tmp_path)
    _run(tmp_path, job, "run3", 3, "--steps", str(N))
    ckpt = sorted((tmp_path / "run3" / "checkpoints").glob("ckpt_*.h5"))[-1]
    for ranks in (2, 1):
        out = f"run3to{ranks}"
        os.makedirs(tmp_path / out)
        # the sensor file travels with the checkpoint it belongs to
        (tmp_path / out / "sensors.nc").write_bytes((tmp_path / "run3" / "sensors.nc").read_bytes())
        _run(tmp_path, job, out, ranks, "--steps", str(2 * N), "--restart", str(ckpt),
             "--dump-state", str(tmp_path / f"st{ranks}.npz"))
        _same_state(_state(reference / "ref.npz"), _state(tmp_path / f"st{ranks}.npz"))
        _same_sensors(reference / "ref", tmp_path / out)


def test_sigkill_of_one_rank_then_restart(tmp_path, reference):
    # rank 1 is killed at step 700, after the checkpoint of step 600 and sensor samples
    # beyond it were written: the restart must drop those samples and redo them exactly
    job = _job(tmp_path)
    res = _run_env(tmp_path, job, "run", 2, {"HPC_MCA_FAULT": "kill:1:700"},
                   "--steps", str(2 * N))
    assert res.returncode != 0
    _run(tmp_path, job, "run", 2, "--steps", str(2 * N), "--restart", "latest",
         "--dump-state", str(tmp_path / "st.npz"))
    _same_state(_state(reference / "ref.npz"), _state(tmp_path / "st.npz"))
    _same_sensors(reference / "ref", tmp_path / "run")


def test_incompatible_job_is_refused_unless_allowed(tmp_path):
    job = _job(tmp_path)
    _run(tmp_path, job, "run", 1, "--steps", "200")
    other = tmp_path / "other.toml"
    other.write_text(job.read_text().replace("young = 210e9", "young = 200e9"))
    res = _run(tmp_path, other, "run", 1, "--restart", "latest", "--steps", "400", expect=2)
    assert "materials[0].young" in res.stderr and "refused" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
    res = _run(tmp_path, other, "run", 1, "--restart", "latest", "--steps", "400",
               "--allow-change", "materials")
    assert "changed since the checkpoint: materials[0].young" in res.stdout


def test_corrupt_checkpoints_are_refused_and_latest_falls_back(tmp_path):
    job = _job(tmp_path, every=100)
    _run(tmp_path, job, "run", 1, "--steps", "300")
    ckpts = sorted((tmp_path / "run" / "checkpoints").glob("ckpt_*.h5"))
    assert len(ckpts) == 2                                 # keep = 2
    newest = ckpts[-1]
    spare = tmp_path / "spare.h5"                          # for the truncation check below
    spare.write_bytes(ckpts[0].read_bytes())
    data = bytearray(newest.read_bytes())
    data[len(data) // 2] ^= 0x10                           # one flipped bit
    newest.write_bytes(bytes(data))
    res = _run(tmp_path, job, "run", 1, "--restart", str(newest), "--steps", "400", expect=2)
    assert str(newest.name) in res.stderr and len(res.stderr.strip().splitlines()) == 1
    res = _run(tmp_path, job, "run", 1, "--restart", "latest", "--steps", "400")
    assert "restart from" in res.stdout and ckpts[0].name in res.stdout
    spare.write_bytes(spare.read_bytes()[:1000])           # truncated
    res = _run(tmp_path, job, "run", 1, "--restart", str(spare), "--steps", "500",
               expect=2)
    assert spare.name in res.stderr and len(res.stderr.strip().splitlines()) == 1


def test_sigterm_checkpoints_and_exits_cleanly(tmp_path, reference):
    job = _job(tmp_path, every=10 ** 6)
    cmd = [mpiexec(), "-n", "2", sys.executable, "-m", "hpc_mca", "run", str(job), "--out",
           str(tmp_path / "run"), "--steps", str(200 * N)]
    proc = subprocess.Popen(cmd, cwd=tmp_path, env=dict(os.environ, PYTHONPATH=ROOT),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while time.time() < deadline and not (tmp_path / "run" / "sensors.nc").exists():
        time.sleep(0.2)
    time.sleep(3.0)                                        # well into the time loop
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, out + err
    assert "stopped on SIGTERM" in out and "--restart latest" in out
    stats = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert stats["stopped"] == "SIGTERM" and stats["last_checkpoint"]
    assert os.path.exists(stats["last_checkpoint"])


def test_walltime_stops_before_the_limit(tmp_path):
    job = _job(tmp_path, every=10 ** 6)
    t0 = time.time()
    res = _run(tmp_path, job, "run", 1, "--walltime", "00:00:06", "--steps", str(10 ** 6))
    assert time.time() - t0 < 30
    assert "stopped on the wall-time limit" in res.stdout
    stats = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert 0 < stats["steps"] < 10 ** 6 and os.path.exists(stats["last_checkpoint"])


def test_checkpoint_method_follows_the_hdf5_build(tmp_path):
    # 2 ranks write collectively through MPI-IO when h5py is built with MPI (the CI runs
    # this file in such a venv too, see tools/ci-mpio.sh), else through the gather path
    from hpc_mca.io.checkpoint import hdf5_has_mpi

    job = _job(tmp_path, every=100)
    res = _run(tmp_path, job, "run", 2, "--steps", "100")
    expect = "mpio" if hdf5_has_mpi() else "gather"
    assert f", {expect}, " in res.stdout, res.stdout


@pytest.mark.parametrize("rank", [0, 1])
def test_sigkill_during_checkpoint_write(tmp_path, reference, rank):
    # a rank dies after the data went into the temporary file of the step-400 checkpoint
    # and before rank 0 sealed and renamed it. Rank 0 dying: no ckpt_400 may appear (the
    # temporary file is ignored) and the restart takes ckpt_200. Rank 1 dying: rank 0 may
    # still finish the publish before the launcher kills it; then ckpt_400 must be valid.
    # Either way the restart reproduces the uninterrupted run exactly.
    from hpc_mca.io.checkpoint import verify_checkpoint

    job = _job(tmp_path)
    res = _run_env(tmp_path, job, "run", 2, {"HPC_MCA_FAULT": f"killckpt:{rank}:400"},
                   "--steps", str(2 * N))
    assert res.returncode != 0
    ck = tmp_path / "run" / "checkpoints"
    assert (ck / "ckpt_000000200.h5").exists()
    if rank == 0:
        assert not (ck / "ckpt_000000400.h5").exists()
        assert list(ck.glob("ckpt_000000400.h5.tmp-*"))        # the half-written one
    elif (ck / "ckpt_000000400.h5").exists():
        verify_checkpoint(ck / "ckpt_000000400.h5")
    res = _run(tmp_path, job, "run", 2, "--steps", str(2 * N), "--restart", "latest",
               "--dump-state", str(tmp_path / "st.npz"))
    assert "restart from" in res.stdout
    _same_state(_state(reference / "ref.npz"), _state(tmp_path / "st.npz"))
    _same_sensors(reference / "ref", tmp_path / "run")
