"""Command-line errors as one line with a did-you-mean, and the ``--version`` text.

argparse reports a mistyped command as "argument command: invalid choice: 'analyse' (choose
from ...)" and a mistyped option as "unrecognized arguments: --stpes" (raised by the top
parser, which no longer knows which command the option was meant for). :func:`suggest_error`
rewrites such messages into one line that names the command, the word that was not
understood and the closest valid word (difflib), e.g.

    hpc-mca: unknown command 'analyse'; did you mean 'analyze'? (commands: run, check, ...)
    hpc-mca run: unknown option '--stpes'; did you mean '--steps'?

:class:`SuggestingParser` is an ``argparse.ArgumentParser`` whose ``error`` prints that line
as ``error: ...`` on stderr and exits with status 2 (bad input), with no usage block.
:class:`VersionAction` prints :func:`version_text` for ``--version``.
"""
import argparse
import difflib
import re
import sys

EXIT_INPUT = 2


def _subparsers_action(parser):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return action
    return None


def _command_in(parser, argv):
    """(name, subparser) of the first word of ``argv`` that is one of ``parser``'s commands,
    or (None, None)."""
    sub = _subparsers_action(parser)
    if sub is None:
        return None, None
    for word in argv:
        if word in sub.choices:
            return word, sub.choices[word]
    return None, None


def _option_strings(parser):
    return [s for action in parser._actions for s in action.option_strings]


def _closest(word, candidates):
    """The candidate closest to ``word`` (difflib ratio >= 0.6), or None."""
    match = difflib.get_close_matches(word, list(candidates), n=1, cutoff=0.6)
    return match[0] if match else None


def _did_you_mean(word, candidates):
    best = _closest(word, candidates)
    return f"; did you mean '{best}'?" if best else ""


def _action_named(parser, name):
    """The action that argparse calls ``name`` in "argument NAME: ..." messages."""
    for action in parser._actions:
        names = {action.dest, "/".join(action.option_strings)}
        if action.metavar is not None:
            names.add(action.metavar if isinstance(action.metavar, str)
                      else " ".join(action.metavar))
        if name in names:
            return action
    return None


def _invalid_choice(parser, name, message):
    """Message for "argument NAME: invalid choice: 'WORD' ...", or None."""
    m = re.search(r"invalid choice: '([^']*)'", message)
    action = _action_named(parser, name)
    if not m or action is None or action.choices is None:
        return None
    word, choices = m.group(1), [str(c) for c in action.choices]
    listed = ", ".join(choices)
    if isinstance(action, argparse._SubParsersAction):
        return (f"{parser.prog}: unknown command '{word}'{_did_you_mean(word, choices)} "
                f"(commands: {listed})")
    return (f"{parser.prog}: {name}: invalid choice '{word}'{_did_you_mean(word, choices)} "
            f"(choose from {listed})")


def _unrecognized(parser, words, argv):
    """Message for "unrecognized arguments: WORDS", naming the command they were given to."""
    command, sub = _command_in(parser, argv)
    target = sub if sub is not None else parser
    options = _option_strings(target) + (_option_strings(parser) if sub is not None else [])
    for word in words:
        if word.startswith("-") and len(word) > 1:
            option = word.split("=", 1)[0]
            return (f"{target.prog}: unknown option '{option}'"
                    f"{_did_you_mean(option, options)}")
    if sub is None and _subparsers_action(parser) is not None:
        choices = list(_subparsers_action(parser).choices)
        return (f"{parser.prog}: unknown command '{words[0]}'"
                f"{_did_you_mean(words[0], choices)} (commands: {', '.join(choices)})")
    return f"{target.prog}: unexpected argument '{words[0]}'"


def suggest_error(parser, message, argv):
    """One-line error text for argparse's ``message`` (without the leading "error: ").

    parser : the parser whose ``error`` was called (the top parser, or a command's
    subparser); message : argparse's message; argv : the words that parser was given
    (for the top parser ``sys.argv[1:]``), used to find the command an option belongs to.
    """
    m = re.match(r"argument (.+?): invalid choice: ", message)
    if m:
        text = _invalid_choice(parser, m.group(1), message)
        if text:
            return text
    m = re.match(r"unrecognized arguments: (.+)$", message)
    if m:
        words = m.group(1).split()
        if words:
            return _unrecognized(parser, words, list(argv))
    m = re.match(r"the following arguments are required: (.+)$", message)
    sub = _subparsers_action(parser)
    if m and sub is not None and m.group(1).split(", ")[0] in (sub.dest, sub.metavar):
        # "hpc-mca --stpes": argparse complains about the missing command first
        known = _option_strings(parser)
        unknown = [w.split("=", 1)[0] for w in argv if w.startswith("-") and len(w) > 1
                   and w.split("=", 1)[0] not in known]
        if unknown:
            return _unrecognized(parser, unknown, [])
        return f"{parser.prog}: missing command (one of: {', '.join(sub.choices)})"
    return f"{parser.prog}: {' '.join(message.split())}"


class SuggestingParser(argparse.ArgumentParser):
    """ArgumentParser whose errors are one line with a did-you-mean, exit status 2.

    Pass it as ``parser_class`` to ``add_subparsers`` too, so that the commands' own errors
    (a bad value of an option) read the same way.
    """

    def parse_known_args(self, args=None, namespace=None):
        # remembered for error(): "unrecognized arguments" comes from the top parser, which
        # must look at the words again to find the command they were given to
        self._argv = list(sys.argv[1:] if args is None else args)
        return super().parse_known_args(args, namespace)

    def error(self, message):
        text = suggest_error(self, message, getattr(self, "_argv", sys.argv[1:]))
        sys.stderr.write(f"error: {text}\n")
        sys.exit(EXIT_INPUT)


def _dist_version(name):
    from importlib import metadata

    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return "not installed"


def version_text():
    """``--version`` text: hpc_mca's version, then Python, numba, mpi4py and the MPI library
    (two lines). Does not start MPI (see :func:`hpc_mca.parallel.launcher.mpi_library_version`).
    """
    import platform

    from hpc_mca import __version__
    from hpc_mca.parallel.launcher import mpi_library_version

    return (f"hpc-mca {__version__}\n"
            f"Python {platform.python_version()}, numba {_dist_version('numba')}, "
            f"mpi4py {_dist_version('mpi4py')}, MPI library: {mpi_library_version()}")


class VersionAction(argparse.Action):
    """``--version``: print :func:`version_text` and exit 0 (the text is built only then)."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS,
                 help="print the versions of hpc_mca, Python, numba, mpi4py and MPI"):
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        print(version_text())
        parser.exit(0)
