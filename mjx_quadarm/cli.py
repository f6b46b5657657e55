"""The ``quadarm`` command line. Each subcommand calls a documented Python function.

Bad input gives a one-line ``quadarm: error: ...`` naming the field, and exit status 2.
"""

from __future__ import annotations

import argparse
import sys
import time


class UsageError(Exception):
    """Bad user input: printed as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    """argparse with its errors on one line (no usage dump), exit status 2."""

    def error(self, message):
        print(f"quadarm: error: {message}", file=sys.stderr)
        sys.exit(2)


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


def _cmd_run(args) -> int:
    from .single import run

    try:
        row, _ = run(args.scenario, args.controller, args.mode, args.k_coup, args.mass, args.length, args.speed,
                     args.plant, args.out, plot=not args.no_plot)
    except ValueError as e:
        raise UsageError(str(e)) from None
    keys = ("status", "rms_error_m", "max_swing_deg", "max_roll_deg", "max_pitch_deg", "max_yaw_deg",
            "settling_time_s", "overshoot_pct", "steady_state_error_cm", "tendon_stretch_max", "slack_fraction",
            "wall_time_s")
    for k in keys:
        v = row[k]
        print(f"{k:24s} {v:.4g}" if isinstance(v, float) else f"{k:24s} {v}")
    print(f"wrote {args.out}/metrics.parquet, timeseries.parquet" + ("" if args.no_plot else ", run.png"))
    return 0


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    parser = _Parser(prog="quadarm", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"mjx_quadarm {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("validate", help="check the analytic model and the plants against MuJoCo")
    p.add_argument("--only", help="comma-separated subset of checks (default: all)")
    p.set_defaults(func=_cmd_validate)

    p = sub.add_parser("run", help="simulate one vehicle in one scenario and write metrics, time series, figure")
    p.add_argument("--scenario", required=True, help="step | figure8 | square | accel_brake")
    p.add_argument("--controller", required=True, help="pd | mcg")
    p.add_argument("--mode", default="none", help="swing compensation of mcg: none | arm | uav | coop")
    p.add_argument("--k-coup", type=float, default=1.0, help="coupling gain in [0, 1] (mcg, mode != none)")
    p.add_argument("--mass", type=float, required=True, help="payload mass m_p [kg]")
    p.add_argument("--length", type=float, required=True, help="cable length l_p [m]")
    p.add_argument("--speed", type=float, default=None, help="path or cruise speed [m/s] (default per scenario)")
    p.add_argument("--plant", default="tendon", help="tendon | rigid")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--no-plot", action="store_true", help="skip run.png")
    p.set_defaults(func=_cmd_run)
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
