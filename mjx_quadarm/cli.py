"""The ``quadarm`` command line. Each subcommand calls a documented Python function.

Bad input gives a one-line ``quadarm: error: ...`` naming the field, and exit status 2.
"""

from __future__ import annotations

import argparse
import sys
import time


class UsageError(Exception):
    """Bad user input: printed as one line, exit status 2."""


def _cmd_validate(args) -> int:
    from .validation import format_table, validate

    names = [n.strip() for n in args.only.split(",") if n.strip()] if args.only else None
    t0 = time.perf_counter()
    try:
        checks = validate(names, progress=lambda n: print(f"running {n} ...", file=sys.stderr, flush=True))
    except ValueError as e:
        raise UsageError(str(e)) from None
    print(format_table(checks))
    failed = [c.name for c in checks if not c.passed]
    print(f"\n{len(checks) - len(failed)} passed, {len(failed)} failed in {time.perf_counter() - t0:.1f} s")
    return 1 if failed else 0


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    parser = argparse.ArgumentParser(prog="quadarm", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"mjx_quadarm {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("validate", help="check the analytic model and the plants against MuJoCo")
    p.add_argument("--only", help="comma-separated subset of checks (default: all)")
    p.set_defaults(func=_cmd_validate)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except UsageError as e:
        print(f"quadarm: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
