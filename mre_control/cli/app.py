"""``mre``: the user's front door (simulate offline; run, report and bench come with the
node suite)."""
from __future__ import annotations

import argparse
import sys
from typing import Sequence

from mre_control.cli.parser import Parser, fail
from mre_control.core.errors import ParameterError


def build_parser() -> Parser:
    """The argument parser of ``mre``."""
    parser = Parser(
        prog='mre', description='Semiactive MRE vibration control of a quarter car: simulate '
                                'offline, run the ROS 2 node suite, report on its bags, '
                                'replay them, benchmark, identify the absorber model, study '
                                'and tune.')
    sub = parser.add_subparsers(dest='command', required=True, metavar='COMMAND')
    from mre_control.cli.simulate import register as _rs
    _rs(sub)
    from mre_control.cli.bench import register as _rbe
    _rbe(sub)
    from mre_control.cli.bag import register as _rb
    _rb(sub)
    from mre_control.cli.replay import register as _rre
    _rre(sub)
    from mre_control.cli.identify import register as _ri
    _ri(sub)
    from mre_control.cli.run import register as _rr
    _rr(sub)
    from mre_control.cli.param import register as _rp
    _rp(sub)
    from mre_control.cli.live import register as _rl
    _rl(sub)
    from mre_control.studies.cli import add_study_parser, add_tune_parser
    add_study_parser(sub)
    add_tune_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``mre``. A bad setting or a file that cannot be read ends the
    command with one line ``mre <command>: error: ...`` and exit code 2; so does a command
    that needs a module not installed here, naming it and how to install it
    (:mod:`.requires`)."""
    from mre_control.cli.requires import exit_missing
    command = 'mre'
    args = argparse.Namespace()
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        command = f'mre {args.command}'
        return int(args.func(args) or 0)
    except (ParameterError, OSError) as exc:
        return fail(args, exc)
    except ImportError as exc:
        return exit_missing(exc, command)


if __name__ == '__main__':
    sys.exit(main())
