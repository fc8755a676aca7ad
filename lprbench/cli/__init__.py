"""The `lprbench` command line. Each subcommand lives in its own module of this package and only composes
stages; nothing below the CLI imports it."""

from __future__ import annotations

import argparse
import importlib
import sys

from lprbench import __version__
from lprbench.errors import LprbenchError

# name -> module of lprbench.cli that defines `add_parser(subparsers)` and `run(args) -> int`
COMMANDS = ("demo", "info", "simulate", "project", "methods", "run", "score", "table", "plot", "train", "bench")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="lprbench",
        description="Benchmark and evaluation harness for LiDAR place recognition.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="examples:\n"
        "  lprbench info 'synth:town?sessions=3&sensor=os2-128&seed=0'\n"
        "  lprbench simulate --format helipr-ouster --sessions 2 --seed 0 --out /tmp/HeLiPR\n"
        "  lprbench info 'helipr:/data/HeLiPR:ouster?sessions=Roundabout01,Roundabout02' --json\n"
        "\nrun `lprbench COMMAND --help` for a command's options and examples.",
    )
    parser.add_argument("--version", action="version", version=f"lprbench {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        module = importlib.import_module(f"lprbench.cli.{name}")
        module.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except LprbenchError as e:
        print(f"lprbench {args.command}: error: {e}", file=sys.stderr)
        return e.exit_code
    except BrokenPipeError:  # output piped into a reader that stopped early (`| head`): not an error
        sys.stderr.close()
        return 0
    except KeyboardInterrupt:
        print(f"lprbench {args.command}: interrupted; finished work is kept and a rerun resumes", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
