"""The project's command lines: bad input ends in one line on stderr and exit status 2; --help
shows every option's default and the command's whole first paragraph; output cut short by the
reader (`| head`) ends the command quietly (run_main)."""
from __future__ import annotations

import argparse
import os
import sys


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Each option's default appended to its help, except None, False and [] (an option without a
    value, or whose help says in words what it defaults to)."""

    def _get_help_string(self, action):
        if action.default is None or action.default is False or action.default == []:
            return action.help
        return super()._get_help_string(action)


class RawHelpFormatter(argparse.RawDescriptionHelpFormatter, HelpFormatter):
    """HelpFormatter, with the description and epilog kept as written (examples, one per line)."""


def summary(doc: str) -> str:
    """The first paragraph of a module's docstring as one line: a whole sentence for --help
    (its first line alone can stop mid-sentence)."""
    return " ".join(doc.strip().split("\n\n")[0].split())


class Parser(argparse.ArgumentParser):
    """argparse, with every error as one line (no usage block) that points to --help."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str):
        message = " ".join(str(message).split())  # one line, whatever the message held
        sys.stderr.write(f"{self.prog}: error: {message} (see --help)\n")
        raise SystemExit(2)


def given(parser: argparse.ArgumentParser, argv) -> set:
    """The destinations of the options that argv names (not those left at their defaults):
    argparse fills in a default only where the namespace lacks the attribute."""
    unset = object()
    namespace = argparse.Namespace(**{a.dest: unset for a in parser._actions if a.dest != argparse.SUPPRESS})
    return {k for k, v in vars(parser.parse_args(argv, namespace)).items() if v is not unset}


def robot_name(text: str) -> str:
    """An option's robot: package://NAME/PATH as it is (dynamics.urdf.robot_file), else a
    non-empty path, made absolute."""
    from dynamics.urdf import PACKAGE

    return text if text.startswith(PACKAGE) else str(nonempty_path(text).resolve())


def nonempty_path(text: str):
    """An option's path: a non-empty one (Path('') would be the current directory)."""
    from pathlib import Path

    if not text.strip():
        raise argparse.ArgumentTypeError(f"{text!r} is not a path")
    return Path(text)


# A process killed by SIGPIPE exits so; Python ignores the signal and raises BrokenPipeError instead.
BROKEN_PIPE_STATUS = 128 + 13


def run_main(main) -> None:
    """Exit with main()'s status. If the reader of stdout has gone (`| head`), stop quietly with
    BROKEN_PIPE_STATUS instead of a traceback, as a command killed by SIGPIPE would."""
    try:
        try:
            status = main()
        finally:
            sys.stdout.flush()   # here, not at exit, where a closed pipe prints "Exception ignored"
    except BrokenPipeError:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())   # nothing left to flush at exit
        status = BROKEN_PIPE_STATUS
    raise SystemExit(status)
