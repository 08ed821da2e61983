"""The ``jaxvs`` command line."""

from __future__ import annotations

import argparse
import sys

from . import __version__

#: Sub-commands that are planned but not built yet, and the issue building each.
_NOT_BUILT = {
    "tune": "gradient gain tuning and export (issue 7)",
    "simulate": "closed-loop simulation of one scenario (issue 6)",
    "evaluate": "batched Monte Carlo evaluation of a gain file (issue 6)",
    "reproduce": "the paper's Exp. I and II with Table-1 gains (issue 6)",
    "bench": "CPU/GPU throughput benchmarks (issue 9)",
}


def _not_built(name: str):
    def run(args) -> int:
        print(
            f"jaxvs {name}: not built yet: {_NOT_BUILT[name]}. "
            "Nothing was run and no file was written.",
            file=sys.stderr,
        )
        return 2

    return run


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="jaxvs",
        description="Position-based visual servoing with sliding-mode control, in JAX.",
    )
    parser.add_argument("--version", action="version", version=f"jaxvs {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, text in _NOT_BUILT.items():
        p = sub.add_parser(name, help=f"{text} [not built yet]")
        p.set_defaults(func=_not_built(name))
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "func", None) is None:
        parser.print_help(sys.stderr)
        return 2
    return int(args.func(args))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
