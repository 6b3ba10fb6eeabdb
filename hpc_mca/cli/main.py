"""``hpc-mca`` command line: ``run`` a job (alone or under mpiexec), ``check`` a job,
``plot``, ``analyze`` and ``compare`` run directories.

Exit codes: 0 success (also a clean stop on a signal or the wall-time limit, after a
checkpoint), 2 bad input (job file, command line, output paths, a job too large for this
machine, a checkpoint that is corrupt or of another job), 3 the simulation stopped on a
numerical failure (message says where and why), 4 an output file could not be written (disk
full, file system gone; the newest checkpoint stays valid). Errors are one line on stderr
starting with ``error:``, printed once (rank 0).
"""
import argparse
import json
import os
import sys
import time
from importlib import resources

EXIT_INPUT = 2
EXIT_NUMERICS = 3
EXIT_OUTPUT = 4
QUANTITIES = ("vx", "vy", "stress_intensity", "pressure")   # recorded at each sensor


def default_job_path():
    """Path of the embedded default job (a small Lamb problem on the grid)."""
    return str(resources.files("hpc_mca") / "jobs" / "default.toml")


def _parser():
    from hpc_mca.cli.suggest import SuggestingParser, VersionAction

    p = SuggestingParser(prog="hpc-mca", description="2D hybrid Wilkins grid / MCA simulations")
    p.add_argument("--version", action=VersionAction)
    sub = p.add_subparsers(dest="command", required=True, parser_class=SuggestingParser)
    r = sub.add_parser("run", help="run a job (use mpiexec -n P for P ranks)")
    r.add_argument("job", nargs="?", help="job file (TOML); default: the embedded default job")
    r.add_argument("--out", help="output directory (overrides output.dir)")
    r.add_argument("--steps", type=int, metavar="N",
                   help="stop when the step counter reaches N (also after a restart); a job "
                        "stopped before its end writes a checkpoint and is recorded as "
                        "stopped, so --restart latest continues it")
    r.add_argument("--overwrite", action="store_true",
                   help="allow writing into an output directory that holds an earlier run "
                        "(its checkpoints are removed)")
    r.add_argument("--force", action="store_true",
                   help="run even if the memory estimate exceeds the available memory")
    r.add_argument("--log", metavar="FILE",
                   help="copy of the run's messages (default OUT/run.log)")
    r.add_argument("--dump-state", metavar="FILE.npz",
                   help="write the final state in global index order (for comparisons)")
    r.add_argument("--restart", metavar="PATH|latest",
                   help="continue from a checkpoint file, or from the newest valid one")
    r.add_argument("--allow-change", metavar="KEY", action="append", default=[],
                   help="job key (or section) that may differ from the checkpointed job, "
                        "e.g. time.end or output; repeatable")
    r.add_argument("--walltime", metavar="HH:MM:SS",
                   help="checkpoint and stop cleanly before this wall-clock limit")
    pl = sub.add_parser("plot", help="wave-field maps of the snapshots and seismograms of "
                                     "the sensors of a run directory (PNG)")
    pl.add_argument("run_dir", help="output directory of a run")
    pl.add_argument("--component", default="vmag", choices=("vmag", "vx", "vy"),
                    help="colour by |v| (default) or a velocity component")
    pl.add_argument("--out", help="where to write the PNGs (default RUN_DIR/plots)")
    an = sub.add_parser("analyze", help="spectra, wavelet scalograms and ridges, friction "
                                        "statistics and a summary table of a run directory "
                                        "(PNG, CSV, MD)")
    an.add_argument("run_dir", help="output directory of a run")
    an.add_argument("--out", help="where to write (default RUN_DIR/analysis)")
    an.add_argument("--sensor", action="append", metavar="NAME",
                    help="sensor to analyse (repeatable; default all)")
    an.add_argument("--quantity", action="append", choices=QUANTITIES,
                    help="recorded quantity to analyse (repeatable; default all)")
    an.add_argument("--discard", type=float, default=0.3,
                    help="running-in fraction left out of the friction statistics and the "
                         "correlations")
    an.add_argument("--unit", default="auto",
                    help="frequency unit of the plots (default: chosen from the data)")
    an.add_argument("--band", type=float, nargs=2, metavar=("F_LO", "F_HI"),
                    help="search band of the scalogram ridge, Hz (default: ±25 %% around "
                         "each record's main peak)")
    an.add_argument("--max-lag", type=float, metavar="SECONDS",
                    help="largest lag of the correlations (default: a quarter of the window)")
    an.add_argument("--surrogates", type=int, default=199,
                    help="phase-randomised surrogates of each significance test (default 199)")
    cm = sub.add_parser("compare", help="spectra and friction records of several runs of one "
                                        "contact spot side by side (PNG, CSV, MD)")
    cm.add_argument("run_dirs", nargs="+", metavar="RUN_DIR", help="two or more run directories")
    cm.add_argument("--out", default="compare", help="where to write (default ./compare)")
    cm.add_argument("--sensor", default="probe", help="sensor whose spectra are compared")
    cm.add_argument("--quantity", action="append", choices=QUANTITIES,
                    help="recorded quantity compared (repeatable; default vx, vy, "
                         "stress_intensity)")
    cm.add_argument("--discard", type=float, default=0.3,
                    help="running-in fraction left out of each record")
    cm.add_argument("--until", type=float, default=None, metavar="SECONDS",
                    help="use each record up to this time only (the same window of runs "
                         "of different lengths)")
    c = sub.add_parser("check", help="validate a job and print its size and cost")
    c.add_argument("job", nargs="?", help="job file (TOML); default: the embedded default job")
    c.add_argument("--ranks", type=int, default=1, help="ranks to estimate the wall time for")
    c.add_argument("--no-calibrate", action="store_true",
                   help="do not measure the kernel rate on this machine (use a nominal rate)")
    c.add_argument("--force", action="store_true",
                   help="describe the job even if its memory estimate exceeds this machine")
    return p


def _fail(world_rank, message, code):
    if world_rank == 0:
        sys.stderr.write(f"error: {message}\n")
        sys.stderr.flush()
    return code


def _load(path):
    """Load and validate a job file (TOML, schema); raise JobError. What can only be
    checked by building the scene is checked by scenes.assemble (after the size check)."""
    from hpc_mca.config import load_job

    return load_job(path)


def cmd_check(args):
    from hpc_mca.config import JobError
    from hpc_mca.config.sizes import check_fits, describe_memory, estimate_memory
    from hpc_mca.engine.estimate import describe_job

    if args.ranks < 1:
        return _fail(0, "check: --ranks must be >= 1", EXIT_INPUT)
    try:
        job = _load(args.job or default_job_path())
        check_fits(job, args.ranks, force=args.force)
    except JobError as exc:
        return _fail(0, str(exc), EXIT_INPUT)
    from hpc_mca.scenes.assemble import AssemblyError
    try:
        text = describe_job(job, ranks=args.ranks, calibrate_rate=not args.no_calibrate)
    except AssemblyError as exc:
        return _fail(0, f"{job.source}: {exc}", EXIT_INPUT)
    print(text)
    print(describe_memory(estimate_memory(job, args.ranks)))
    return 0


class _Stops:
    """Stop requests that arrive before the run exists (signals during start-up)."""
    reason = None
    runner = None


def _install_stop_signals(stops):
    """SIGTERM / SIGUSR1 (what batch systems send before a limit): stop at the next step
    boundary, agreed by all ranks, after writing a checkpoint. Installed first thing, so a
    signal during start-up is kept for the run instead of killing a rank."""
    import signal

    def handler(signum, frame):
        stops.reason = signal.Signals(signum).name
        if stops.runner is not None:
            stops.runner.stop_requested = stops.reason

    for sig in (signal.SIGTERM, signal.SIGUSR1):
        signal.signal(sig, handler)


def _preflight(world, args, job, out_dir):
    """Every check that must pass before anything is written (rank 0 decides)."""
    problem = None
    if world.rank == 0:
        from hpc_mca.config import JobError
        from hpc_mca.config.compat import check_allow_change
        from hpc_mca.io.preflight import check_outputs
        try:
            check_allow_change(args.allow_change)
        except JobError as exc:
            problem = str(exc)
        if problem is None:
            problem = check_outputs(out_dir, job.checkpoint.dir or None, args.dump_state,
                                    job.checkpoint.method, args.overwrite, args.restart)
    return world.bcast(problem)


def cmd_run(args):
    from hpc_mca.config import JobError
    from hpc_mca.parallel.comm import init
    from hpc_mca.parallel.launcher import launched_rank, launcher_mismatch

    stops = _Stops()
    _install_stop_signals(stops)
    world = init()
    problem = launcher_mismatch(world.size)
    if problem:
        return _fail(launched_rank(), problem, EXIT_INPUT)
    try:
        job = _load(args.job or default_job_path())
        if args.steps is not None and args.steps < 1:
            raise JobError("run: --steps must be >= 1")
        from hpc_mca.config.sizes import check_fits
        check_fits(job, world.size, force=args.force, dump_state=bool(args.dump_state))
    except JobError as exc:
        return _fail(world.rank, str(exc), EXIT_INPUT)
    walltime = None
    if args.walltime is not None:
        walltime = _parse_hms(args.walltime)
        if walltime is None:
            return _fail(world.rank, f"run: --walltime '{args.walltime}': expected HH:MM:SS",
                         EXIT_INPUT)
    out_dir = args.out or job.output.dir
    problem = _preflight(world, args, job, out_dir)
    if problem:
        return _fail(world.rank, problem, EXIT_INPUT)

    from hpc_mca.engine.checkpointing import RestartError
    from hpc_mca.engine.runner import Runner, SimulationError
    from hpc_mca.grid.solver import GridError
    from hpc_mca.io import OutputError
    from hpc_mca.io.checkpoint import CheckpointError
    from hpc_mca.scenes.assemble import AssemblyError, assemble

    restart = None
    if args.restart is not None:
        restart = _resolve_restart(world, args.restart, job, out_dir)
        if restart.startswith("error:"):
            return _fail(world.rank, restart[len("error: "):], EXIT_INPUT)
    try:
        model = assemble(job, world)              # nothing is written before this passes
    except (AssemblyError, GridError) as exc:
        return _fail(world.rank, f"{job.source}: {exc}", EXIT_INPUT)
    problem = None
    if world.rank == 0:
        problem = _prepare_output(out_dir, fresh_overwrite=args.overwrite and restart is None,
                                  checkpoint_dir=job.checkpoint.dir or None)
    problem = world.bcast(problem)
    if problem:
        return _fail(world.rank, problem, EXIT_INPUT)
    log = _RunLog(world.rank, args.log or os.path.join(out_dir, "run.log"))
    try:
        runner = Runner(model, out_dir=out_dir, max_steps=args.steps, restart=restart,
                        allow_change=tuple(args.allow_change), log=log.print)
    except (RestartError, CheckpointError, AssemblyError, GridError, SimulationError) as exc:
        log.close()
        return _fail(world.rank, f"{job.source}: {exc}", EXIT_INPUT)
    except OutputError as exc:
        log.close()
        return _fail(world.rank, str(exc), EXIT_OUTPUT)
    runner.provenance = _provenance(world, args)
    runner.log_write = log.write
    stops.runner = runner
    if stops.reason is not None:
        runner.stop_requested = stops.reason
    guard = _WallGuard(walltime, job.checkpoint.every_wall)
    n_automata = runner.automaton_count()          # collective
    try:
        log.print(f"hpc_mca {runner.provenance['version']}: job '{job.name}' on {world.size} "
                  f"rank(s): {runner.zone_count()} zones, {n_automata} automata, "
                  f"dt = {runner.step_size():.4e} s, ~{runner.estimated_steps()} steps, "
                  f"output in {out_dir}")
        if world.rank == 0:
            with open(os.path.join(out_dir, "job.toml"), "w") as f:
                f.write(job.text)
        seconds = runner.compile()
        if seconds > 1.0:
            log.print(f"compiled the kernels in {seconds:.1f} s (first run only: they are "
                      "cached for later runs)")
        stats = runner.run(wall_guard=guard)
    except (SimulationError, GridError) as exc:
        try:
            if runner.recorder is not None:
                runner.recorder.flush()
            runner.close()
        except OutputError:
            pass
        keep = f"; last good checkpoint: {runner.last_checkpoint[1]}" \
            if runner.last_checkpoint else ""
        log.close()
        return _fail(world.rank, f"simulation stopped: {exc}{keep}", EXIT_NUMERICS)
    except OutputError as exc:
        keep = f"; the newest checkpoint {runner.last_checkpoint[1]} is valid" \
            if runner.last_checkpoint else ""
        log.close()
        return _fail(world.rank, f"output failed: {exc}{keep}", EXIT_OUTPUT)
    except CheckpointError as exc:
        log.close()
        return _fail(world.rank, str(exc), EXIT_INPUT)
    state = runner.gather_state() if args.dump_state else None
    try:
        runner.close()
    except OutputError as exc:
        log.close()
        return _fail(world.rank, f"output failed: {exc}", EXIT_OUTPUT)
    stats.update(runner.provenance)
    if world.rank == 0:
        with open(os.path.join(out_dir, "summary.json"), "w") as f:
            json.dump(stats, f, indent=2)
        if state is not None:
            import numpy as np
            np.savez(args.dump_state, time=runner.t, step=runner.step, **state)
    if stats["stopped"]:
        from hpc_mca.parallel.launcher import resume_command
        job_arg = args.job or default_job_path()
        log.print(f"stopped on {stats['stopped']} at step {stats['steps']} "
                  f"(t = {stats['time']:.6e} s); checkpoint {stats['last_checkpoint']}\n"
                  f"resume with: {resume_command(world.size, job_arg, out_dir)}")
    log.close()
    return 0


def _provenance(world, args):
    """Who ran what, where and when (summary.json, the netCDF attributes)."""
    import datetime
    import socket

    from hpc_mca import __version__
    return {"version": __version__, "command": " ".join(sys.argv), "ranks": world.size,
            "host": socket.gethostname(),
            "started": datetime.datetime.now(datetime.timezone.utc).isoformat(
                timespec="seconds")}


class _RunLog:
    """Rank 0's messages to stdout and to the run log (start-up lines, progress, warnings,
    end summary)."""

    def __init__(self, rank, path):
        self.rank = rank
        self.file = None
        if rank == 0 and path:
            try:
                self.file = open(path, "a", encoding="utf-8")
            except OSError:
                self.file = None

    def print(self, *parts, **kwargs):
        if self.rank != 0:
            return
        text = " ".join(str(p) for p in parts)
        print(text, flush=True)
        self.write(text + "\n")

    def write(self, text):
        if self.file is not None:
            try:
                self.file.write(text)
                self.file.flush()
            except OSError:
                self.file = None

    def close(self):
        if self.file is not None:
            self.file.close()
            self.file = None


def _parse_hms(text):
    parts = text.split(":")
    if len(parts) != 3 or not all(p.isdigit() for p in parts):
        return None
    h, m, s = (int(p) for p in parts)
    if m >= 60 or s >= 60:
        return None
    return 3600 * h + 60 * m + s


def _resolve_restart(world, spec, job, out_dir):
    """Checkpoint path for --restart, or 'error: ...' (decided on rank 0, broadcast)."""
    result = None
    if world.rank == 0:
        from hpc_mca.io.checkpoint import CheckpointError, find_latest_valid, verify_checkpoint

        ckpt_dir = job.checkpoint.dir or os.path.join(out_dir, "checkpoints")
        if spec == "latest":
            found = find_latest_valid(ckpt_dir) if os.path.isdir(ckpt_dir) else None
            result = str(found) if found else f"error: --restart latest: no valid checkpoint in {ckpt_dir}"
        elif not os.path.exists(spec):
            result = f"error: --restart {spec}: no such file"
        else:
            try:
                verify_checkpoint(spec)
                result = spec
            except CheckpointError as exc:
                result = f"error: {exc}"
    return world.bcast(result)


class _WallGuard:
    """Polled on rank 0 before each step: wall-time limit and wall-clock checkpoints."""

    def __init__(self, limit_s, every_wall_s):
        self.limit = limit_s
        self.every = every_wall_s
        self.t0 = time.monotonic()
        self.last = self.t0
        self.step_s = 0.0
        self.t_prev = None

    def __call__(self, sim):
        now = time.monotonic()
        if self.t_prev is not None:
            self.step_s = max(self.step_s * 0.9, now - self.t_prev)
        self.t_prev = now
        if self.limit is not None:
            # margin: a few steps, twice the last checkpoint's duration, and 2 % of the limit
            margin = 5 * self.step_s + 2 * getattr(sim, "checkpoint_seconds", 1.0) \
                + 0.02 * self.limit
            if now - self.t0 + margin >= self.limit:
                sim.stop_requested = sim.stop_requested or "the wall-time limit"
        if self.every > 0 and now - self.last >= self.every:
            sim.wall_checkpoint_due = True
            self.last = now


def _prepare_output(out_dir, fresh_overwrite=False, checkpoint_dir=None):
    """Create the output directory (the pre-flight has checked it); with a fresh
    ``--overwrite`` run, remove the earlier run's checkpoints, so that pruning and
    ``--restart latest`` see this run's only. Returns an error message or None."""
    try:
        os.makedirs(out_dir, exist_ok=True)
        if fresh_overwrite:
            import glob
            ckpt_dir = checkpoint_dir or os.path.join(out_dir, "checkpoints")
            for old in glob.glob(os.path.join(ckpt_dir, "ckpt_*.h5*")):
                os.remove(old)
    except OSError as exc:
        return f"output.dir '{out_dir}': {exc.strerror}"
    return None


def main(argv=None):
    args = _parser().parse_args(argv)
    if args.command == "check":
        return cmd_check(args)
    if args.command == "plot":
        return cmd_plot(args)
    if args.command == "analyze":
        return cmd_analyze(args)
    if args.command == "compare":
        return cmd_compare(args)
    return cmd_run(args)


def _plot_extra_missing(command):
    """One-line message if the plot extra (matplotlib, PyWavelets) cannot be imported."""
    for module, package in (("matplotlib", "matplotlib"), ("pywt", "PyWavelets")):
        try:
            __import__(module)
        except ImportError:
            return (f"{command}: needs the plot extra ({package} is not installed): "
                    "pip install 'hpc_mca[plot]'")
    return None


def cmd_compare(args):
    missing = _plot_extra_missing("compare")
    if missing:
        return _fail(0, missing, EXIT_INPUT)
    if len(args.run_dirs) < 2:
        return _fail(0, "compare: needs at least two run directories", EXIT_INPUT)
    for d in args.run_dirs:
        if not os.path.isfile(os.path.join(d, "sensors.nc")):
            return _fail(0, f"compare: {d}: not a run directory with sensors.nc", EXIT_INPUT)
    if not 0.0 <= args.discard < 1.0:
        return _fail(0, "compare: --discard must be in [0, 1)", EXIT_INPUT)
    if args.until is not None and not args.until > 0.0:
        return _fail(0, "compare: --until must be a time > 0 s", EXIT_INPUT)
    from hpc_mca.analysis.compare import compare_runs

    try:
        written = compare_runs(args.run_dirs, args.out, sensor=args.sensor,
                               discard=args.discard, until=args.until,
                               quantities=args.quantity)
    except ValueError as exc:
        return _fail(0, f"compare: {exc}", EXIT_INPUT)
    for path in written:
        print(path)
    return 0


def cmd_analyze(args):
    missing = _plot_extra_missing("analyze")
    if missing:
        return _fail(0, missing, EXIT_INPUT)
    if not os.path.isdir(args.run_dir):
        return _fail(0, f"analyze: {args.run_dir}: no such run directory", EXIT_INPUT)
    if not os.path.isfile(os.path.join(args.run_dir, "sensors.nc")):
        return _fail(0, f"analyze: {args.run_dir}: no sensors.nc in it", EXIT_INPUT)
    if not 0.0 <= args.discard < 1.0:
        return _fail(0, "analyze: --discard must be in [0, 1)", EXIT_INPUT)
    if args.band is not None and not 0.0 < args.band[0] < args.band[1]:
        return _fail(0, "analyze: --band F_LO F_HI must satisfy 0 < F_LO < F_HI (Hz)",
                     EXIT_INPUT)
    if args.max_lag is not None and not args.max_lag > 0.0:
        return _fail(0, "analyze: --max-lag must be a time > 0 s", EXIT_INPUT)
    if args.surrogates < 19:
        return _fail(0, "analyze: --surrogates must be >= 19 (p-values of 0.05 need them)",
                     EXIT_INPUT)
    if args.unit != "auto" and args.unit not in ("THz", "GHz", "MHz", "kHz", "Hz"):
        return _fail(0, f"analyze: --unit {args.unit!r}: use auto, THz, GHz, MHz, kHz or Hz",
                     EXIT_INPUT)
    from hpc_mca.analysis.report import SelectionError, analyze_run

    try:
        written = analyze_run(args.run_dir, args.out, discard=args.discard, unit=args.unit,
                              sensors=args.sensor, quantities=args.quantity,
                              n_surrogates=args.surrogates, max_lag=args.max_lag,
                              band=tuple(args.band) if args.band else None)
    except SelectionError as exc:
        return _fail(0, f"analyze: {exc}", EXIT_INPUT)
    for path in written:
        print(path)
    return 0


def cmd_plot(args):
    missing = _plot_extra_missing("plot")
    if missing:
        return _fail(0, missing, EXIT_INPUT)
    if not os.path.isdir(args.run_dir):
        return _fail(0, f"plot: {args.run_dir}: no such run directory", EXIT_INPUT)
    from hpc_mca.analysis.plots import plot_run

    written = plot_run(args.run_dir, args.out or os.path.join(args.run_dir, "plots"),
                       component=args.component)
    for path in written:
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
