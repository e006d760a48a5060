"""The ``o4a`` command: one subcommand per experiment or tool."""

from __future__ import annotations

import argparse
import sys


def build_parser() -> argparse.ArgumentParser:
    from experiments import duckieformer, duckietown, indoor, maze

    parser = argparse.ArgumentParser(
        prog="o4a", description="One-4-All / Duckie-Former experiments in JAX."
    )
    sub = parser.add_subparsers(dest="command", required=True)
    maze.add_parser(sub)
    indoor.add_parser(sub)
    duckietown.add_parser(sub)
    duckieformer.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError) as e:
        print(f"o4a {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
