"""Command line: ``pardem <command> [options]``.

To add a command, write ``_cmd_<name>(args) -> int`` (and optionally
``_args_<name>(parser)`` to declare its options) and register it in COMMANDS.
"""

from __future__ import annotations

import argparse
import json


def _args_info(p):
    p.add_argument("--json", action="store_true", help="print as JSON")


def _cmd_info(args):
    from pardem.comm import get_comm
    from pardem.info import collect_info, format_info

    comm = get_comm()
    info = collect_info(comm)
    if comm.rank == 0:
        print(json.dumps(info, indent=1) if args.json else format_info(info), flush=True)
    return 0


# name -> (handler, one-line help, add_arguments or None)
COMMANDS = {
    "info": (_cmd_info, "print versions, MPI library, parallel HDF5 status, ranks", _args_info),
}


def build_parser():
    parser = argparse.ArgumentParser(prog="pardem", description="MPI-parallel DEM for cohesive powders")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (func, help_text, add_args) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if add_args is not None:
            add_args(p)
        p.set_defaults(_func=func)
    return parser


def main(argv=None):
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    return args._func(args)


if __name__ == "__main__":
    raise SystemExit(main())
