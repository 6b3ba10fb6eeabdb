"""``hpc-mca`` command line: ``run`` a job (alone or under mpiexec), ``check`` a job.

Exit codes: 0 success, 2 bad input (job file, command line, output directory),
3 the simulation stopped on a numerical failure (message says where and why).
Errors are one line on stderr starting with ``error:``, printed once (rank 0).
"""
import argparse
import json
import os
import sys
import time
from importlib import resources

EXIT_INPUT = 2
EXIT_NUMERICS = 3
QUANTITIES = ("vx", "vy", "stress_intensity", "pressure")   # recorded at each sensor


class _Parser(argparse.ArgumentParser):
    def error(self, message):          # one line, exit 2, as for any other bad input
        sys.stderr.write(f"error: {self.prog}: {message}\n")
        sys.exit(EXIT_INPUT)


def default_job_path():
    """Path of the embedded default job (a small Lamb problem on the grid)."""
    return str(resources.files("hpc_mca") / "jobs" / "default.toml")


def _parser():
    p = _Parser(prog="hpc-mca", description="2D hybrid Wilkins grid / MCA simulations")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    r = sub.add_parser("run", help="run a job (use mpiexec -n P for P ranks)")
    r.add_argument("job", nargs="?", help="job file (TOML); default: the embedded default job")
    r.add_argument("--out", help="output directory (overrides output.dir)")
    r.add_argument("--steps", type=int, help="stop after this many steps")
    r.add_argument("--overwrite", action="store_true",
                   help="allow writing into an output directory that holds an earlier run")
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
    return p


def _fail(world_rank, message, code):
    if world_rank == 0:
        sys.stderr.write(f"error: {message}\n")
        sys.stderr.flush()
    return code


def _load(path):
    """Load and fully validate a job (TOML, schema, buildable scene); raise JobError."""
    from hpc_mca.config import JobError, load_job
    from hpc_mca.scenes.build import SceneError, grid_parts

    job = load_job(path)
    try:
        grid_parts(job)
    except SceneError as exc:
        raise JobError(f"{job.source}: {exc}") from None
    return job


def cmd_check(args):
    from hpc_mca.config import JobError
    from hpc_mca.engine.estimate import describe_job

    try:
        job = _load(args.job or default_job_path())
    except JobError as exc:
        return _fail(0, str(exc), EXIT_INPUT)
    if args.ranks < 1:
        return _fail(0, "check: --ranks must be >= 1", EXIT_INPUT)
    from hpc_mca.scenes.assemble import AssemblyError
    try:
        text = describe_job(job, ranks=args.ranks, calibrate_rate=not args.no_calibrate)
    except AssemblyError as exc:
        return _fail(0, f"{job.source}: {exc}", EXIT_INPUT)
    print(text)
    return 0


def cmd_run(args):
    from hpc_mca.config import JobError
    from hpc_mca.parallel.comm import init

    world = init()
    try:
        job = _load(args.job or default_job_path())
    except JobError as exc:
        return _fail(world.rank, str(exc), EXIT_INPUT)
    if args.steps is not None and args.steps < 1:
        return _fail(world.rank, "run: --steps must be >= 1", EXIT_INPUT)
    walltime = None
    if args.walltime is not None:
        walltime = _parse_hms(args.walltime)
        if walltime is None:
            return _fail(world.rank, f"run: --walltime '{args.walltime}': expected HH:MM:SS",
                         EXIT_INPUT)
    out_dir = args.out or job.output.dir
    problem = None
    if world.rank == 0:
        problem = _prepare_output(out_dir, args.overwrite or args.restart is not None)
    problem = world.bcast(problem)
    if problem:
        return _fail(world.rank, problem, EXIT_INPUT)

    from hpc_mca.engine.checkpointing import RestartError
    from hpc_mca.engine.simulation import Simulation, SimulationError
    from hpc_mca.grid.solver import GridError
    from hpc_mca.io.checkpoint import CheckpointError

    restart = None
    if args.restart is not None:
        restart = _resolve_restart(world, args.restart, job, out_dir)
        if restart.startswith("error:"):
            return _fail(world.rank, restart[len("error: "):], EXIT_INPUT)
    from hpc_mca.scenes.assemble import AssemblyError

    sim = None
    try:
        sim = Simulation(job, world, out_dir=out_dir, max_steps=args.steps, restart=restart,
                         allow_change=tuple(args.allow_change))
    except (RestartError, CheckpointError, OSError, AssemblyError, GridError,
            SimulationError) as exc:
        return _fail(world.rank, f"{job.source}: {exc}", EXIT_INPUT)
    _install_stop_signals(sim)
    guard = _WallGuard(walltime, job.checkpoint.every_wall)
    n_automata = sim.automaton_count()          # collective
    try:
        if world.rank == 0:
            print(f"hpc_mca: job '{job.name}' on {world.size} rank(s): "
                  f"{sim.zone_count()} zones, {n_automata} automata, "
                  f"dt = {sim.step_size():.4e} s, "
                  f"~{sim.estimated_steps()} steps, output in {out_dir}", flush=True)
            with open(os.path.join(out_dir, "job.toml"), "w") as f:
                f.write(job.text)
        stats = sim.run(wall_guard=guard)
    except (SimulationError, GridError) as exc:
        if sim.recorder is not None:
            sim.recorder.flush()
            sim.close()
        keep = f"; last good checkpoint: {sim.last_checkpoint[1]}" if sim.last_checkpoint else ""
        return _fail(world.rank, f"simulation stopped: {exc}{keep}", EXIT_NUMERICS)
    except CheckpointError as exc:
        return _fail(world.rank, str(exc), EXIT_INPUT)
    state = sim.gather_state() if args.dump_state else None
    sim.close()
    if world.rank == 0:
        with open(os.path.join(out_dir, "summary.json"), "w") as f:
            json.dump(stats, f, indent=2)
        if state is not None:
            import numpy as np
            np.savez(args.dump_state, time=sim.t, step=sim.step, **state)
        if stats["stopped"]:
            job_arg = args.job or default_job_path()
            print(f"stopped on {stats['stopped']} at step {stats['steps']} "
                  f"(t = {stats['time']:.6e} s); checkpoint {stats['last_checkpoint']}\n"
                  f"resume with: mpiexec -n {world.size} hpc-mca run {job_arg} --out {out_dir} "
                  f"--restart latest", flush=True)
    return 0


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


def _install_stop_signals(sim):
    """SIGTERM / SIGUSR1 (what batch systems send before a limit): stop at the next step
    boundary, agreed by all ranks, after writing a checkpoint."""
    import signal

    def handler(signum, frame):
        sim.stop_requested = signal.Signals(signum).name

    for sig in (signal.SIGTERM, signal.SIGUSR1):
        signal.signal(sig, handler)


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


def _prepare_output(out_dir, overwrite):
    """Create the output directory; return an error message or None."""
    marker = os.path.join(out_dir, "summary.json")
    sensors = os.path.join(out_dir, "sensors.nc")
    if not overwrite and (os.path.exists(marker) or os.path.exists(sensors)):
        return (f"output.dir '{out_dir}' already holds a run; pass --overwrite or choose "
                "another directory with --out")
    try:
        os.makedirs(out_dir, exist_ok=True)
        probe = os.path.join(out_dir, f".write-test-{os.getpid()}-{time.time_ns()}")
        with open(probe, "w"):
            pass
        os.remove(probe)
    except OSError as exc:
        return f"output.dir '{out_dir}' is not writable: {exc.strerror}"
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
