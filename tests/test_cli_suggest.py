"""Command-line errors with a did-you-mean, and --version (hpc_mca/cli/suggest.py), on a
parser built like hpc-mca's (commands run, plot, analyze, compare, check)."""
import json
import os
import subprocess
import sys

import pytest

from helpers import ROOT
from hpc_mca.cli.suggest import SuggestingParser, VersionAction, suggest_error


def _parser():
    p = SuggestingParser(prog="hpc-mca")
    p.add_argument("--version", action=VersionAction)
    sub = p.add_subparsers(dest="command", required=True, parser_class=SuggestingParser)
    r = sub.add_parser("run")
    r.add_argument("job", nargs="?")
    for opt in ("--out", "--dump-state", "--restart", "--walltime"):
        r.add_argument(opt)
    r.add_argument("--steps", type=int)
    r.add_argument("--overwrite", action="store_true")
    r.add_argument("--allow-change", action="append", default=[])
    pl = sub.add_parser("plot")
    pl.add_argument("run_dir")
    pl.add_argument("--component", default="vmag", choices=("vmag", "vx", "vy"))
    an = sub.add_parser("analyze")
    an.add_argument("run_dir")
    an.add_argument("--discard", type=float, default=0.3)
    cm = sub.add_parser("compare")
    cm.add_argument("run_dirs", nargs="+")
    c = sub.add_parser("check")
    c.add_argument("job", nargs="?")
    c.add_argument("--ranks", type=int, default=1)
    c.add_argument("--no-calibrate", action="store_true")
    return p


def _error(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        _parser().parse_args(argv)
    err = capsys.readouterr().err
    assert exc.value.code == 2
    assert len(err.splitlines()) == 1 and "usage:" not in err, err   # one line, no usage
    return err.strip()


@pytest.mark.parametrize("argv,expected", [
    (["analyse", "out"], "error: hpc-mca: unknown command 'analyse'; did you mean 'analyze'? "
                         "(commands: run, plot, analyze, compare, check)"),
    (["chekc"], "error: hpc-mca: unknown command 'chekc'; did you mean 'check'? "
                "(commands: run, plot, analyze, compare, check)"),
    (["run", "--stpes", "10"], "error: hpc-mca run: unknown option '--stpes'; "
                               "did you mean '--steps'?"),
    (["run", "job.toml", "--stpes=10"], "error: hpc-mca run: unknown option '--stpes'; "
                                        "did you mean '--steps'?"),
    (["run", "--overwirte"], "error: hpc-mca run: unknown option '--overwirte'; "
                             "did you mean '--overwrite'?"),
    (["check", "--rnaks", "2"], "error: hpc-mca check: unknown option '--rnaks'; "
                                "did you mean '--ranks'?"),
    (["plot", "out", "--component", "vmg"],
     "error: hpc-mca plot: --component: invalid choice 'vmg'; did you mean 'vmag'? "
     "(choose from vmag, vx, vy)"),
    (["--verison"], "error: hpc-mca: unknown option '--verison'; did you mean '--version'?"),
])
def test_did_you_mean(argv, expected, capsys):
    assert _error(argv, capsys) == expected


@pytest.mark.parametrize("argv,expected", [
    (["frobnicate"], "error: hpc-mca: unknown command 'frobnicate' "
                     "(commands: run, plot, analyze, compare, check)"),
    (["run", "--zzz"], "error: hpc-mca run: unknown option '--zzz'"),
    (["run", "a.toml", "b.toml"], "error: hpc-mca run: unexpected argument 'b.toml'"),
    ([], "error: hpc-mca: missing command (one of: run, plot, analyze, compare, check)"),
    (["run", "--steps", "ten"], "error: hpc-mca run: argument --steps: invalid int value: "
                                "'ten'"),
    (["analyze"], "error: hpc-mca analyze: the following arguments are required: run_dir"),
])
def test_no_suggestion_when_nothing_is_close(argv, expected, capsys):
    # a did-you-mean only for a close word; other argparse errors keep their wording
    assert _error(argv, capsys) == expected


def test_options_of_the_command_given():
    # the option is looked up in the command named in argv, not in the others
    p = _parser()
    msg = suggest_error(p, "unrecognized arguments: --componnet", ["plot", "out",
                                                                   "--componnet"])
    assert msg == "hpc-mca plot: unknown option '--componnet'; did you mean '--component'?"
    msg = suggest_error(p, "unrecognized arguments: --componnet", ["run", "--componnet"])
    assert msg == "hpc-mca run: unknown option '--componnet'"


def test_valid_command_lines_still_parse():
    args = _parser().parse_args(["run", "j.toml", "--steps", "5", "--allow-change", "time.end"])
    assert (args.command, args.job, args.steps, args.allow_change) == \
        ("run", "j.toml", 5, ["time.end"])


def test_version_text_names_every_component():
    # in a fresh process: the text must not start MPI (MPI could not be started later)
    code = ("import json, platform, sys\n"
            "from importlib import metadata\n"
            "from hpc_mca.cli.suggest import version_text\n"
            "text = version_text()\n"
            "from mpi4py import MPI\n"
            "print(json.dumps({'text': text, 'init': MPI.Is_initialized(),\n"
            "  'lib': MPI.Get_library_version(), 'py': platform.python_version(),\n"
            "  'numba': metadata.version('numba'), 'mpi4py': metadata.version('mpi4py')}))\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=dict(os.environ, PYTHONPATH=ROOT), timeout=60)
    assert res.returncode == 0, res.stderr
    info = json.loads(res.stdout)
    import hpc_mca
    first, second = info["text"].splitlines()
    assert first == f"hpc-mca {hpc_mca.__version__}"
    assert f"Python {info['py']}" in second and f"numba {info['numba']}" in second
    assert f"mpi4py {info['mpi4py']}" in second
    lib_first_line = " ".join(info["lib"].splitlines()[0].split())
    assert second.endswith(f"MPI library: {lib_first_line}"), second
    assert info["init"] is False


def test_version_option_exits_0(capsys):
    # the action itself; its text is checked above (in a process of its own)
    import hpc_mca.cli.suggest as suggest
    p = _parser()
    orig = suggest.version_text
    suggest.version_text = lambda: "hpc-mca X"
    try:
        with pytest.raises(SystemExit) as exc:
            p.parse_args(["--version"])
    finally:
        suggest.version_text = orig
    assert exc.value.code == 0 and capsys.readouterr().out == "hpc-mca X\n"
