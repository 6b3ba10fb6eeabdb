"""Fault injection: ranks killed at random steps and in the middle of checkpoint writes.

The default job (grid bodies and a layer of automata with breaking and welding links,
sensors and friction records) runs on 2 ranks with a checkpoint every 40 steps. A chain of
runs is killed one after the other by the engine's fault hook: ``HPC_MCA_FAULT=
"kill:RANK:STEP"`` (SIGKILL of that rank when the step counter reaches STEP) or
``"killckpt:RANK:STEP"`` (SIGKILL after that step's checkpoint data is in its temporary
file, before it is sealed and renamed), each continued with ``--restart latest``. The
ranks, steps and kinds are drawn from a fixed seed. The last restart runs to the end and
its final state (``--dump-state``: every array, compared bitwise) and its sensor records
(every variable, bitwise, no gap, no duplicate) must equal those of an uninterrupted run;
no temporary checkpoint file may be left behind. No tolerance anywhere: a restart
continues the same arithmetic.
"""
import os
import random
import subprocess
import sys

import numpy as np
import pytest

from helpers import ROOT, mpiexec

pytestmark = [pytest.mark.slow, pytest.mark.mpi]

STEPS = 400          # steps of the whole run
EVERY = 40           # checkpoint cadence, steps
FAULTS = 4           # kills in a row before the last restart
SEED = 5             # the draw: kill 1@108, killckpt 0@120, kill 0@135, killckpt 1@160


def _job(tmp_path):
    text = open(os.path.join(ROOT, "hpc_mca", "jobs", "default.toml")).read()
    text += f"\n[checkpoint]\nevery_steps = {EVERY}\nkeep = 2\n"
    path = tmp_path / "job.toml"
    path.write_text(text)
    return path


def _run(tmp_path, job, out, *args, fault=None):
    env = dict(os.environ, PYTHONPATH=ROOT)
    env.pop("HPC_MCA_FAULT", None)
    if fault:
        env["HPC_MCA_FAULT"] = fault
    cmd = [mpiexec(), "-n", "2", sys.executable, "-m", "hpc_mca", "run", str(job), "--out",
           str(tmp_path / out), "--steps", str(STEPS), *args]
    return subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=180)


def _faults(rng):
    """FAULTS (kind, rank, step) with increasing steps in (EVERY, STEPS): each fires in the
    run that resumes from the newest checkpoint before it. A killckpt step is a checkpoint
    step. The first fault comes after one checkpoint is complete (else there is nothing to
    restart from, which is an input error, not a fault)."""
    out, last = [], EVERY
    for k in range(FAULTS):
        room = (STEPS - last) // (FAULTS - k + 1)
        if rng.random() < 0.5:
            first = max((last // EVERY + 1) * EVERY, 2 * EVERY)
            step = first + EVERY * rng.randrange(max(1, room // EVERY))
            out.append(("killckpt", rng.randrange(2), min(step, STEPS - EVERY)))
        else:
            out.append(("kill", rng.randrange(2), last + 1 + rng.randrange(max(1, room))))
        last = out[-1][2]
    return out


def _sensors(out_dir):
    import xarray as xr

    with xr.open_dataset(out_dir / "sensors.nc") as ds:
        return {k: ds[k].values.copy() for k in list(ds.data_vars) + ["time"]}


def test_kills_at_random_moments_then_restart_equals_uninterrupted(tmp_path):
    job = _job(tmp_path)
    ref = _run(tmp_path, job, "ref", "--dump-state", str(tmp_path / "ref.npz"))
    assert ref.returncode == 0, ref.stdout + ref.stderr
    plan = _faults(random.Random(SEED))
    for n, (kind, rank, step) in enumerate(plan):
        extra = ("--restart", "latest") if n else ()
        res = _run(tmp_path, job, "run", *extra, fault=f"{kind}:{rank}:{step}")
        # killed: neither finished (0) nor refused as bad input (2, e.g. nothing to restart)
        assert res.returncode not in (0, 2), f"{kind}:{rank}:{step}: {res.returncode}\n" \
                                             f"{res.stdout}\n{res.stderr}"
        assert (tmp_path / "run" / "checkpoints").is_dir()
    res = _run(tmp_path, job, "run", "--restart", "latest",
               "--dump-state", str(tmp_path / "run.npz"))
    assert res.returncode == 0, f"{plan}\n{res.stdout}\n{res.stderr}"
    assert "restart from" in res.stdout
    a, b = np.load(tmp_path / "ref.npz"), np.load(tmp_path / "run.npz")
    assert sorted(a.files) == sorted(b.files)
    for k in a.files:
        assert a[k].dtype == b[k].dtype and a[k].tobytes() == b[k].tobytes(), (plan, k)
    ra, rb = _sensors(tmp_path / "ref"), _sensors(tmp_path / "run")
    assert sorted(ra) == sorted(rb)
    for k in ra:
        assert ra[k].shape == rb[k].shape and ra[k].tobytes() == rb[k].tobytes(), (plan, k)
    left = [p for p in os.listdir(tmp_path / "run" / "checkpoints") if ".tmp-" in p]
    assert left == [], left


def test_the_plan_kills_in_checkpoint_writes_and_between_them():
    # the fixed seed must give both kinds of fault on both ranks, else the test above
    # would not exercise what it claims
    plan = _faults(random.Random(SEED))
    assert {k for k, _, _ in plan} == {"kill", "killckpt"}
    assert {r for _, r, _ in plan} == {0, 1}
    steps = [s for _, _, s in plan]
    assert steps == sorted(steps) and len(set(steps)) == FAULTS and steps[-1] < STEPS
    assert all(s % EVERY == 0 for k, _, s in plan if k == "killckpt")
