"""The batch scripts of jobs/ driven by fake schedulers, and the jobs' output directories.

jobs/slurm.sbatch, jobs/pbs.sh and jobs/run_segments.sh run unchanged (pbs.sh with the task
count edited in its #PBS line, the documented edit) under fake ``sbatch``/``srun``/
``scontrol``/``qsub``/``qstat`` commands put first on PATH. The fakes record their
arguments; the fake schedulers queue what is submitted and the tests run the queue the way
the batch systems do: each job from a copy of its script in a spool directory that is
deleted when the job ends (so a script that resubmits "$0" loses its chain), in the submit
directory (Slurm) or in $HOME (PBS). ``srun`` starts its tasks through the venv's real
``mpiexec`` (one MPI job, as ``--mpi=pmi2`` does), or as independent processes (the PMI
trap); a fake ``hpc-mca`` follows a plan (stop, finish, fail) so that every branch of the
scripts is reached in a fraction of a second. One test runs the real code on a tiny job
through the whole Slurm chain.
"""
import glob
import json
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import tomllib

import pytest

from helpers import ROOT

VENV_BIN = os.path.dirname(sys.executable)
SCRIPT_TIMEOUT = 240          # s per batch job: a hung script fails the test

# -- fakes ----------------------------------------------------------------------------------
# Every fake appends {"cmd", "argv", "cwd", "env"} to $FAKE_STATE/calls.jsonl.
_RECORD = r'''
import json, os, sys
STATE = os.environ["FAKE_STATE"]
def record(cmd, extra=None):
    entry = {"cmd": cmd, "argv": sys.argv[1:], "cwd": os.getcwd(),
             "env": {k: v for k, v in os.environ.items()
                     if k.startswith(("SLURM_", "PBS_", "PMI_", "OMPI_", "HPC_MCA_"))
                     or k in ("JOB", "OUT", "SEGMENT")}}
    entry.update(extra or {})
    with open(os.path.join(STATE, "calls.jsonl"), "a") as f:
        f.write(json.dumps(entry) + "\n")
def next_id():
    path = os.path.join(STATE, "next_id")
    n = int(open(path).read()) if os.path.exists(path) else 101
    open(path, "w").write(str(n + 1))
    return n
def enqueue(job):
    with open(os.path.join(STATE, "queue.jsonl"), "a") as f:
        f.write(json.dumps(job) + "\n")
def find_job(job_id):
    for line in open(os.path.join(STATE, "queue.jsonl")):
        job = json.loads(line)
        if str(job["id"]) == str(job_id).split(".")[0]:
            return job
'''

FAKE_SBATCH = _RECORD + r'''
record("sbatch")
args, opts, script = sys.argv[1:], {}, None
i = 0
while i < len(args):
    a = args[i]
    if a.startswith("--") and "=" in a:
        k, v = a[2:].split("=", 1); opts[k] = v
    elif a in ("-n", "-J"):
        opts[{"-n": "ntasks", "-J": "job-name"}[a]] = args[i + 1]; i += 1
    elif not a.startswith("-"):
        script = a; break
    i += 1
text = open(script).read()
def directive(name, default):
    for line in text.splitlines():
        if line.startswith(f"#SBATCH --{name}="):
            return line.split("=", 1)[1].strip()
    return default
env = {}
export = opts.get("export", "ALL")
if export.split(",")[0] == "ALL":
    env.update(os.environ)
for pair in export.split(",")[1:] if export.startswith("ALL") else export.split(","):
    k, v = pair.split("=", 1); env[k] = v
job_id = next_id()
enqueue({"id": job_id, "script": os.path.abspath(script), "cwd": os.getcwd(), "env": env,
         "ntasks": int(opts.get("ntasks") or directive("ntasks", "1")),
         "name": opts.get("job-name") or directive("job-name", "sbatch"),
         "dependency": opts.get("dependency")})
print(f"Submitted batch job {job_id}")
'''

FAKE_SCONTROL = _RECORD + r'''
record("scontrol")
assert sys.argv[1:3] == ["show", "job"], sys.argv
job = find_job(sys.argv[3])
command = os.environ.get("FAKE_SCONTROL_COMMAND", job["script"])
print(f"JobId={job['id']} JobName={job['name']}\n   UserId=me(1000) GroupId=me(1000)\n"
      f"   JobState=RUNNING Reason=None Dependency=(null)\n   NumTasks={job['ntasks']}\n"
      f"   Command={command}\n   WorkDir={job['cwd']}\n   StdOut={job['cwd']}/x.log")
'''

# srun: options up to the first word that is not one; then the command.
#   FAKE_SRUN_MODE=mpi (default): the tasks are one MPI job (the venv's mpiexec), as with
#     --mpi=pmi2; FAKE_SRUN_MODE=independent: SLURM_NTASKS separate processes that do not
#     know of each other, as with a PMI the ranks do not understand; =pmix: the same with
#     the PMIx variables srun --mpi=pmix sets.
#   $FAKE_STATE/usr1_once: send SIGUSR1 to the job step once it reports progress (what
#     --signal=USR1@300 does before the time limit), then delete the file. Progress lines
#     come from rank 0 inside the time loop, whose every step is collective: all ranks are
#     past their start-up then (a rank signalled before it installed its handler would die).
FAKE_SRUN = _RECORD + r'''
import signal, subprocess
record("srun")
args = sys.argv[1:]
while args and args[0].startswith("-"):
    args = args[1:]
n = int(os.environ["SLURM_NTASKS"])
env = dict(os.environ, SLURM_STEP_NUM_TASKS=str(n))
mode = os.environ.get("FAKE_SRUN_MODE", "mpi")
if mode in ("independent", "pmix"):
    pmix = {"PMIX_RANK": "", "PMIX_NAMESPACE": "slurm.pmix.1.0"} if mode == "pmix" else {}
    procs = [subprocess.Popen(args, env=dict(env, SLURM_PROCID=str(r),
                                             **{k: v or str(r) for k, v in pmix.items()}))
             for r in range(n)]
    sys.exit(max(p.wait() for p in procs))
mpiexec = os.path.join(os.environ["FAKE_VENV_BIN"], "mpiexec")
flag = os.path.join(STATE, "usr1_once")
if not os.path.exists(flag) or "run" not in args:
    sys.exit(subprocess.call([mpiexec, "-n", str(n)] + args, env=env))
os.remove(flag)
p = subprocess.Popen([mpiexec, "-n", str(n)] + args, env=env, stdout=subprocess.PIPE,
                     text=True)
sent = False
for line in p.stdout:
    sys.stdout.write(line); sys.stdout.flush()
    if line.lstrip().startswith("step ") and not sent:
        p.send_signal(signal.SIGUSR1)
        sent = True
sys.exit(p.wait())
'''

FAKE_QSUB = _RECORD + r'''
record("qsub")
args, opts, script = sys.argv[1:], {}, None
i = 0
while i < len(args):
    a = args[i]
    if a in ("-v", "-W", "-l", "-N", "-q"):
        opts[a] = args[i + 1]; i += 2; continue
    if not a.startswith("-"):
        script = a; break
    i += 1
text = open(script).read()
walltime, ntasks = "01:00:00", 1
for line in text.splitlines():
    if line.startswith("#PBS -l walltime="):
        walltime = line.split("=", 1)[1].strip()
    if line.startswith("#PBS -l nodes="):
        ntasks = int(line.split("ppn=")[1])
env = {k: os.environ[k] for k in ("PATH", "HOME", "FAKE_STATE", "FAKE_VENV_BIN",
                                  "PYTHONPATH", "NUMBA_CACHE_DIR") if k in os.environ}
for pair in opts.get("-v", "").split(","):
    if pair:
        k, v = pair.split("=", 1); env[k] = v
job_id = next_id()
args_text = " ".join(sys.argv[1:])
enqueue({"id": job_id, "script": os.path.abspath(script), "cwd": os.getcwd(), "env": env,
         "ntasks": ntasks, "walltime": walltime, "submit_args": args_text,
         "dependency": opts.get("-W")})
print(f"{job_id}.fakepbs")
'''

# qstat -f folds lines at 78 characters with a newline and a tab, as PBS does
FAKE_QSTAT = _RECORD + r'''
record("qstat")
assert sys.argv[1] == "-f", sys.argv
job = find_job(sys.argv[2])
def fold(line, width=78):
    parts = [line[:width]] + [line[k:k + width] for k in range(width, len(line), width)]
    return "\n\t".join(parts)
print(f"Job Id: {job['id']}.fakepbs\n    Job_Name = hpc_mca\n    job_state = R")
print(f"    Resource_List.walltime = {os.environ.get('FAKE_WALLTIME', job['walltime'])}")
print(fold(f"    Submit_arguments = {job['submit_args']}"))
print(f"    Variable_List = PBS_O_WORKDIR={job['cwd']}")
'''

# A system mpiexec of another MPI (Open MPI's mpirun): N processes that the wheel's MPI
# sees as N separate worlds, each told OMPI_COMM_WORLD_SIZE=N.
FAKE_OTHER_MPIEXEC = _RECORD + r'''
import subprocess
record("other-mpiexec")
args = sys.argv[1:]
assert args[0] == "-n", args
n, cmd = int(args[1]), args[2:]
procs = [subprocess.Popen(cmd, env=dict(os.environ, OMPI_COMM_WORLD_SIZE=str(n),
                                        OMPI_COMM_WORLD_RANK=str(r))) for r in range(n)]
sys.exit(max(p.wait() for p in procs))
'''

# hpc-mca following $FAKE_STATE/plan (one line per run, rank 0 consumes it):
#   stop REASON STEPS | finish STEPS | exit CODE | hang   (hang: wait for SIGTERM, then stop)
FAKE_HPC_MCA = _RECORD + r'''
import signal, time
rank = int(os.environ.get("PMI_RANK", "0"))
# every process marks its start (the SIGTERM test waits until all have started); only
# rank 0 plays the run, the others end at once
open(os.path.join(STATE, f"started.{rank}"), "w").close()
if rank != 0:
    sys.exit(0)
record("hpc-mca")
args = sys.argv[1:]
out = args[args.index("--out") + 1]
plan_path = os.path.join(STATE, "plan")
lines = open(plan_path).read().splitlines()
action, rest = lines[0].split()[0], lines[0].split()[1:]
open(plan_path, "w").write("\n".join(lines[1:]) + "\n")
def stop(reason, steps):
    os.makedirs(os.path.join(out, "checkpoints"), exist_ok=True)
    ckpt = os.path.join(out, "checkpoints", f"ckpt_{steps:09d}.h5")
    open(ckpt, "w").close()
    json.dump({"steps": steps, "stopped": reason, "last_checkpoint": ckpt},
              open(os.path.join(out, "summary.json"), "w"), indent=2)
    print(f"stopped on {reason} at step {steps}; checkpoint {ckpt}\n"
          f"resume with: mpiexec -n 2 hpc-mca run JOB --out {out} --restart latest")
    sys.exit(0)
os.makedirs(out, exist_ok=True)
print(f"hpc_mca: job 'fake' on ? rank(s), output in {out}", flush=True)
if action == "stop":
    stop(rest[0], int(rest[1]))
if action == "finish":
    json.dump({"steps": int(rest[0]), "stopped": None},
              open(os.path.join(out, "summary.json"), "w"), indent=2)
    sys.exit(0)
if action == "exit":
    sys.stderr.write("error: fake failure\n")
    sys.exit(int(rest[0]))
if action == "hang":
    signal.signal(signal.SIGTERM, lambda s, f: stop("SIGTERM", 77))
    # the rank that hangs marks that its handler is installed (the others have ended)
    open(os.path.join(STATE, f"hanging.{rank}"), "w").close()
    time.sleep(60)
    sys.exit(9)
'''


class Cluster:
    """A fake batch system in ``tmp``: bin/ with the fakes first on PATH, state/ with the
    queue, the recorded calls and the fake hpc-mca's plan, work/ as the submit directory."""

    def __init__(self, tmp, fake_hpc_mca=True):
        self.tmp = tmp
        self.bin = tmp / "bin"
        self.state = tmp / "state"
        self.work = tmp / "work"
        for d in (self.bin, self.state, self.work, tmp / "home", tmp / "spool"):
            d.mkdir()
        fakes = {"sbatch": FAKE_SBATCH, "srun": FAKE_SRUN, "scontrol": FAKE_SCONTROL,
                 "qsub": FAKE_QSUB, "qstat": FAKE_QSTAT, "other-mpiexec": FAKE_OTHER_MPIEXEC}
        if fake_hpc_mca:
            fakes["hpc-mca"] = FAKE_HPC_MCA
        for name, code in fakes.items():
            path = self.bin / name
            path.write_text(f"#!{sys.executable}\n{code}")
            path.chmod(0o755)
        # the user's login environment: the venv on PATH (as after its activation) behind
        # the fakes, hpc_mca importable from this checkout
        self.env = {k: v for k, v in os.environ.items()
                    if not k.startswith(("SLURM_", "PBS_", "PMI_", "PMIX_", "OMPI_"))}
        self.env.update(PATH=f"{self.bin}:{VENV_BIN}:{os.environ.get('PATH', '/usr/bin')}",
                        HOME=str(tmp / "home"), FAKE_STATE=str(self.state),
                        FAKE_VENV_BIN=VENV_BIN,
                        PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
        self.logs = {}

    def plan(self, *lines):
        (self.state / "plan").write_text("\n".join(lines) + "\n")

    def submit(self, cmd, env=None):
        res = subprocess.run(cmd, cwd=self.work, env=dict(self.env, **(env or {})),
                             capture_output=True, text=True, timeout=60)
        assert res.returncode == 0, res.stdout + res.stderr
        return res.stdout

    def queue(self):
        path = self.state / "queue.jsonl"
        return [json.loads(x) for x in path.read_text().splitlines()] if path.exists() else []

    def calls(self, cmd=None):
        path = self.state / "calls.jsonl"
        calls = [json.loads(x) for x in path.read_text().splitlines()] if path.exists() else []
        return [c for c in calls if cmd is None or c["cmd"] == cmd]

    def run_queue(self, kind, max_jobs=10):
        """Run the queued jobs in order, as the batch system would; {id: (rc, log)}."""
        done = 0
        while True:
            pending = [j for j in self.queue() if j["id"] not in self.logs]
            if not pending:
                return self.logs
            assert done < max_jobs, "the chain does not end"
            job = pending[0]
            dep = job.get("dependency")
            if dep:      # afterany:<id>: the job it waits for has ended
                assert int(dep.split(":")[-1].split(".")[0]) in self.logs, dep
            spool = self.tmp / "spool" / f"job{job['id']}"
            spool.mkdir()
            script = spool / ("slurm_script" if kind == "slurm" else f"{job['id']}.SC")
            shutil.copy(job["script"], script)
            env = dict(job["env"])
            for k in list(env):
                if k.startswith(("SLURM_", "PBS_")):
                    del env[k]
            if kind == "slurm":
                env.update(SLURM_JOB_ID=str(job["id"]), SLURM_NTASKS=str(job["ntasks"]),
                           SLURM_SUBMIT_DIR=job["cwd"], SLURM_JOB_NAME=job["name"],
                           SLURM_PROCID="0")
                cwd = job["cwd"]
            else:
                nodefile = spool / "nodefile"
                # Hydra reads the node file: this host, so that it starts the ranks here
                nodefile.write_text(f"{socket.gethostname()}\n" * job["ntasks"])
                env.update(PBS_JOBID=f"{job['id']}.fakepbs", PBS_O_WORKDIR=job["cwd"],
                           PBS_NODEFILE=str(nodefile), PBS_JOBNAME="hpc_mca")
                cwd = str(self.tmp / "home")
            res = subprocess.run(["bash", str(script)], cwd=cwd, env=env, capture_output=True,
                                 text=True, timeout=SCRIPT_TIMEOUT)
            shutil.rmtree(spool)                 # the batch system deletes its copy
            self.logs[job["id"]] = (res.returncode, res.stdout + res.stderr)
            done += 1


SLURM = os.path.join(ROOT, "jobs", "slurm.sbatch")
PBS = os.path.join(ROOT, "jobs", "pbs.sh")
SEGMENTS = os.path.join(ROOT, "jobs", "run_segments.sh")
TINY = """
[time]
steps = {steps}
courant = 0.5
[[materials]]
name = "steel"
density = 7800.0
young = 210e9
poisson = 0.3
[[blocks]]
kind = "grid"
material = "steel"
x = [0.0, 0.01]
y = [0.0, 0.004]
cell = 0.001
[[boundaries]]
side = "top"
type = "velocity"
vy = {{ type = "ricker", amplitude = 1.0, frequency = 2e5, delay = 1e-5 }}
[[sensors]]
name = "a"
x = 0.005
y = 0.002
[output]
dir = "{out}"
"""


def _slurm(tmp_path, *plan, fake_hpc_mca=True, steps=100, env=None):
    c = Cluster(tmp_path, fake_hpc_mca=fake_hpc_mca)
    (c.work / "tiny.toml").write_text(TINY.format(steps=steps, out="output/tiny"))
    if plan:
        c.plan(*plan)
    c.submit(["sbatch", "--ntasks=2", "--export=ALL,JOB=tiny.toml", SLURM], env=env)
    return c


def _one_line_error(log):
    return [x for x in log.splitlines() if x.startswith("error:")]


# -- Slurm ----------------------------------------------------------------------------------
def test_slurm_chain_resubmits_the_original_until_finished(tmp_path):
    c = _slurm(tmp_path, "stop SIGUSR1 40", "stop SIGUSR1 80", "finish 100")
    logs = c.run_queue("slurm")
    assert [rc for rc, _ in logs.values()] == [0, 0, 0], logs
    assert "== job finished" in logs[103][1]
    subs = c.calls("sbatch")
    assert len(subs) == 3                       # the user's, then one per stopped segment
    out = os.path.realpath(c.work / "output" / "tiny")     # the job's [output] dir
    job = os.path.realpath(c.work / "tiny.toml")
    for seg, call in enumerate(subs[1:], start=2):
        argv = call["argv"]
        # the original script by absolute path, not the deleted spool copy ($0)
        assert argv[-1] == SLURM, argv
        assert f"--dependency=afterany:{99 + seg}" in argv
        assert "--ntasks=2" in argv              # the task count given at submission
        export = next(a for a in argv if a.startswith("--export="))
        assert f"JOB={job}" in export and f"OUT={out}" in export, export
        assert f"SEGMENT={seg}" in export and f"HPC_MCA_SCRIPT={SLURM}" in export
    # the tasks are launched with the PMI the mpich wheel understands
    assert all(call["argv"][0] == "--mpi=pmi2" for call in c.calls("srun"))
    runs = c.calls("hpc-mca")
    assert len(runs) == 3
    assert "--restart" not in runs[0]["argv"]
    assert all(r["argv"][-2:] == ["--restart", "latest"] for r in runs[1:])
    assert all(r["argv"][r["argv"].index("--out") + 1] == out for r in runs)
    assert all(r["env"]["SLURM_STEP_NUM_TASKS"] == "2" for r in runs)


@pytest.mark.parametrize("code", [2, 3])
def test_slurm_failed_run_is_not_resubmitted(tmp_path, code):
    c = _slurm(tmp_path, f"exit {code}")
    logs = c.run_queue("slurm")
    (rc, log), = logs.values()
    assert rc == code and f"hpc-mca exited with {code}: not resubmitting" in log, log
    assert len(c.calls("sbatch")) == 1


def test_slurm_stop_on_sigterm_ends_the_chain(tmp_path):
    # scancel / preemption: the run checkpoints, and the script does not resubmit
    c = _slurm(tmp_path, "stop SIGTERM 50")
    (rc, log), = c.run_queue("slurm").values()
    assert rc == 0 and "stopped on SIGTERM: not resubmitting" in log, log
    assert len(c.calls("sbatch")) == 1


def test_slurm_rank_mismatch_stops_before_the_run(tmp_path):
    # srun starts 2 processes that know nothing of each other (a launcher with no PMI the
    # wheel's MPI understands): each would run the job as a 1-rank world
    c = _slurm(tmp_path, "finish 100", env={"FAKE_SRUN_MODE": "independent"})
    (rc, log), = c.run_queue("slurm").values()
    assert rc == 2, log
    errors = _one_line_error(log)
    assert len(errors) == 1, log              # printed once, by the launcher's first task
    assert "started 2 processes (SLURM_STEP_NUM_TASKS=2)" in errors[0]
    assert "srun --mpi=pmi2 -n 2" in errors[0]
    assert "not running, not resubmitting" in log and "Traceback" not in log
    assert c.calls("hpc-mca") == [] and len(c.calls("sbatch")) == 1


def test_slurm_pmix_launch_stops_before_the_run(tmp_path):
    # srun --mpi=pmix: the wheel's MPICH aborts in MPI_Init ("launcher not compatible with
    # PMI1 client"); the script stops before the run and does not resubmit
    c = _slurm(tmp_path, "finish 100", env={"FAKE_SRUN_MODE": "pmix"})
    (rc, log), = c.run_queue("slurm").values()
    assert rc == 2 and "not running, not resubmitting" in log, log
    assert c.calls("hpc-mca") == [] and len(c.calls("sbatch")) == 1


def test_slurm_without_the_original_script_says_how_to_resubmit(tmp_path):
    c = _slurm(tmp_path, "stop SIGUSR1 40", env={"FAKE_SCONTROL_COMMAND": "(null)"})
    (rc, log), = c.run_queue("slurm").values()
    assert rc == 1 and "cannot find this script's original" in log, log
    assert "resubmit with: sbatch --export=ALL,JOB=" in log and "SEGMENT=2" in log
    assert len(c.calls("sbatch")) == 1


def test_slurm_max_segments(tmp_path):
    c = _slurm(tmp_path, "stop SIGUSR1 40", "stop SIGUSR1 80", env={"MAX_SEGMENTS": "2"})
    logs = c.run_queue("slurm")
    assert len(logs) == 2 and "stopped after 2 segments" in logs[102][1]


@pytest.mark.mpi
def test_slurm_chain_runs_the_real_code(tmp_path):
    # the real hpc-mca on 2 ranks: the first segment gets SIGUSR1 (as from --signal) soon
    # after it started, checkpoints and stops; its resubmission resumes and finishes
    c = _slurm(tmp_path, fake_hpc_mca=False, steps=8000)
    (c.state / "usr1_once").write_text("")
    logs = c.run_queue("slurm")
    assert [rc for rc, _ in logs.values()] == [0, 0], logs
    first, second = logs[101][1], logs[102][1]
    assert "stopped on SIGUSR1" in first and "resume with:" in first, first
    assert "submitting segment 2" in first and "MPI sees 2 rank(s)" in first
    assert "restart from" in second and "== job finished" in second, second
    out = c.work / "output" / "tiny"
    stats = json.loads((out / "summary.json").read_text())
    assert stats["stopped"] is None and stats["steps"] == 8000 and stats["ranks"] == 2
    assert 0 < stats["segment_steps"] < 8000      # the second segment did only the rest
    assert c.calls("sbatch")[1]["argv"][-1] == SLURM


# -- PBS ------------------------------------------------------------------------------------
def _pbs(tmp_path, *plan, walltime="01:00:00", variables=""):
    c = Cluster(tmp_path)
    script = c.work / "pbs.sh"
    # the documented edit: the task count in the #PBS line
    text = open(PBS).read().replace("#PBS -l nodes=1:ppn=4", "#PBS -l nodes=1:ppn=2")
    script.write_text(text.replace("#PBS -l walltime=24:00:00", f"#PBS -l walltime={walltime}"))
    (c.work / "tiny.toml").write_text(TINY.format(steps=100, out="output/tiny"))
    c.plan(*plan)
    c.submit(["qsub", "-v", "JOB=tiny.toml" + variables, "pbs.sh"])
    return c, str(script)


def test_pbs_chain_resubmits_with_a_dependency(tmp_path):
    c, script = _pbs(tmp_path, "stop the-wall-time-limit 40", "finish 100")
    t0 = time.monotonic()
    logs = c.run_queue("pbs")
    queue_s = time.monotonic() - t0
    assert [rc for rc, _ in logs.values()] == [0, 0], logs
    qsubs = c.calls("qsub")
    assert len(qsubs) == 2
    argv = qsubs[1]["argv"]
    assert argv[-1] == script and argv[argv.index("-W") + 1] == "depend=afterany:101.fakepbs"
    v = argv[argv.index("-v") + 1]
    # the original's path came from the folded Submit_arguments line of qstat -f
    assert f"HPC_MCA_SCRIPT={script}" in v and "SEGMENT=2" in v
    assert f"JOB={os.path.realpath(c.work / 'tiny.toml')}" in v
    runs = c.calls("hpc-mca")
    assert len(runs) == 2 and runs[1]["argv"][-2:] == ["--restart", "latest"]
    assert runs[0]["cwd"] == str(c.work)         # ran in PBS_O_WORKDIR, not $HOME
    # --walltime = the job's walltime (1 h from qstat) minus MARGIN (600 s) minus the
    # seconds the script has run before it computed it: at most the queue's whole run (+1 s
    # of rounding to whole seconds), however loaded the machine
    wall = runs[0]["argv"][runs[0]["argv"].index("--walltime") + 1]
    h, m, s = (int(v) for v in wall.split(":"))
    assert 3000 - math.ceil(queue_s) - 1 <= 3600 * h + 60 * m + s <= 3000, (wall, queue_s)


def test_pbs_finished_run_is_not_resubmitted(tmp_path):
    c, _ = _pbs(tmp_path, "finish 100")
    (rc, log), = c.run_queue("pbs").values()
    assert rc == 0 and "== job finished" in log and len(c.calls("qsub")) == 1


def test_pbs_rank_mismatch_with_another_mpiexec(tmp_path):
    # a system mpiexec (here a fake Open MPI one) given as MPIEXEC: refused before the run
    other = tmp_path / "bin" / "other-mpiexec"
    c, _ = _pbs(tmp_path, "finish 100", variables=f",MPIEXEC={other}")
    (rc, log), = c.run_queue("pbs").values()
    assert rc == 2, log
    errors = _one_line_error(log)
    assert len(errors) == 1 and "started 2 processes (OMPI_COMM_WORLD_SIZE=2)" in errors[0]
    assert f"{VENV_BIN}/mpiexec -n 2" in errors[0], errors
    assert "not running, not resubmitting" in log
    assert c.calls("hpc-mca") == [] and len(c.calls("qsub")) == 1


def test_pbs_walltime_shorter_than_the_margin(tmp_path):
    c, _ = _pbs(tmp_path, "finish 100", walltime="00:05:00")
    (rc, log), = c.run_queue("pbs").values()
    assert rc == 2 and "leaves less than a minute" in log and c.calls("hpc-mca") == []


# -- run_segments.sh ------------------------------------------------------------------------
def _segments(c, *args, env=None, **kw):
    return subprocess.Popen(["bash", SEGMENTS, "tiny.toml", "out", *args], cwd=c.work,
                            env=dict(c.env, **(env or {})), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, **kw)


def test_run_segments_until_finished(tmp_path):
    c = Cluster(tmp_path)
    c.plan("stop the-wall-time-limit 40", "stop the-wall-time-limit 80", "finish 100")
    p = _segments(c, "2", "00:10:00")
    out, _ = p.communicate(timeout=SCRIPT_TIMEOUT)
    assert p.returncode == 0 and "== job finished" in out, out
    runs = c.calls("hpc-mca")
    assert len(runs) == 3 and "--restart" not in runs[0]["argv"]
    assert all(r["argv"][-2:] == ["--restart", "latest"] for r in runs[1:])
    assert all(r["argv"][r["argv"].index("--walltime") + 1] == "00:10:00" for r in runs)
    assert all(r["env"]["PMI_SIZE"] == "2" for r in runs)     # the venv's own mpiexec


@pytest.mark.parametrize("plan,code,needle", [
    (("exit 3",), 3, "hpc-mca exited with 3"),
    (("stop the-wall-time-limit 40", "stop the-wall-time-limit 40"), 1, "no progress"),
])
def test_run_segments_stops_on_failure(tmp_path, plan, code, needle):
    c = Cluster(tmp_path)
    c.plan(*plan)
    p = _segments(c, "2", "00:10:00")
    out, _ = p.communicate(timeout=SCRIPT_TIMEOUT)
    assert p.returncode == code and needle in out, out


def test_run_segments_sigterm_stops_cleanly(tmp_path):
    c = Cluster(tmp_path)
    c.plan("hang", "finish 100")
    p = _segments(c, "2", "00:10:00")
    # signal once both processes have started and rank 0 (the one that hangs: the fake's
    # other ranks end at once) has its handler installed; waiting for a marker from
    # every rank, as before, always ran out the 60 s
    ready = [c.state / "started.0", c.state / "started.1", c.state / "hanging.0"]
    deadline = time.time() + 60
    while not all(m.exists() for m in ready) and time.time() < deadline:
        time.sleep(0.1)
    p.send_signal(signal.SIGTERM)
    out, _ = p.communicate(timeout=SCRIPT_TIMEOUT)
    assert p.returncode == 0, out
    assert "interrupted" in out and "run the script again to continue" in out, out
    stats = json.loads((c.work / "out" / "summary.json").read_text())
    assert stats["stopped"] == "SIGTERM" and len(c.calls("hpc-mca")) == 1


def test_run_segments_refuses_another_mpiexec(tmp_path):
    c = Cluster(tmp_path)
    c.plan("finish 100")
    p = _segments(c, "2", env={"MPIEXEC": str(c.bin / "other-mpiexec")})
    out, _ = p.communicate(timeout=SCRIPT_TIMEOUT)
    assert p.returncode == 2 and "started 2 processes" in out, out
    assert c.calls("hpc-mca") == []


# -- job files --------------------------------------------------------------------------------
def test_every_job_has_its_own_output_dir():
    from hpc_mca.config import load_job

    paths = sorted(glob.glob(os.path.join(ROOT, "jobs", "*.toml")))
    paths.append(os.path.join(ROOT, "hpc_mca", "jobs", "default.toml"))
    assert len(paths) >= 10
    dirs = {}
    for path in paths:
        with open(path, "rb") as f:
            # its own line, not the default ("output") that every job without one shares
            assert "dir" in tomllib.load(f).get("output", {}), f"{path}: no [output] dir"
        out = os.path.normpath(load_job(path).output.dir)
        assert out not in dirs, f"{path} and {dirs[out]} both write {out}"
        dirs[out] = path


@pytest.mark.skipif(shutil.which("shellcheck") is None, reason="shellcheck not installed")
def test_scripts_pass_shellcheck():
    res = subprocess.run(["shellcheck", SLURM, PBS, SEGMENTS], capture_output=True, text=True,
                         timeout=60)
    assert res.returncode == 0, res.stdout + res.stderr
