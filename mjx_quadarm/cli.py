"""The ``quadarm`` command line. Each subcommand calls a documented Python function.

Exit statuses (``core.errors``): 0 success; 2 bad input (one line ``quadarm: error: ...`` naming
the field); 3 a run that could not go on although its input was fine (one line: the distributed
runtime, another process of a sweep that failed or was lost); 75 ``--max-seconds`` spent (the
finished work is kept; rerun to go on); 130 Ctrl-C; 1 an unexpected error (a bug: the traceback).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

_STARTED = time.monotonic()  # --max-seconds counts from here, before the heavy imports
from pathlib import Path  # noqa: E402

from mjx_quadarm.analysis.summary import format_table, summary  # noqa: E402
from mjx_quadarm.sweep import supervisor  # noqa: E402
from mjx_quadarm.core import interrupt  # noqa: E402
from mjx_quadarm.core.errors import EXIT_BUDGET, EXIT_SPEC, BudgetSpent, RunFailure, SpecError  # noqa: E402
from mjx_quadarm.core.outdir import check_writable  # noqa: E402
from mjx_quadarm.plant.versions import MujocoPairError, check_mujoco_pair  # noqa: E402


class UsageError(Exception):
    """Bad user input: printed as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    """argparse with its errors on one line (no usage dump), exit status 2."""

    def error(self, message):
        print(f"quadarm: error: {message}", file=sys.stderr)
        sys.exit(2)


def _cmd_info(args) -> int:
    from mjx_quadarm.core.environment import format_info, info

    print(format_info(info()))
    return 0


def _cmd_validate(args) -> int:
    from mjx_quadarm.checks.validation import format_table, validate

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
    from mjx_quadarm.sweep.one_run import run

    try:
        row, _ = run(args.scenario, args.controller, args.mode, args.k_coup, args.mass, args.length, args.speed,
                     args.plant, args.out, seed=args.seed, plot=not args.no_plot, horizon_s=args.horizon,
                     gains=args.gains, estimator=args.estimator, model=args.model, sysid=args.sysid,
                     rls_acceleration=args.rls_acceleration, plant_config=args.plant_config)
    except ValueError as e:
        raise UsageError(str(e)) from None
    keys = ("status", "rms_error_m", "max_swing_deg", "max_roll_deg", "max_pitch_deg", "max_yaw_deg",
            "settling_time_s", "overshoot_pct", "steady_state_error_cm", "tendon_stretch_max", "slack_fraction",
            "mp_hat_final", "rls_convergence_time_s", "wall_time_s")
    for k in keys:
        v = row[k]
        print(f"{k:24s} {v:.4g}" if isinstance(v, float) else f"{k:24s} {v}")
    print(f"wrote {args.out}/metrics.parquet, timeseries.parquet" + ("" if args.no_plot else ", run.png"))
    return 0


def _interrupted() -> int:
    """After a Ctrl-C: the message, and 130 (``console_main`` leaves without interpreter teardown)."""
    print(f"quadarm: {interrupt.message()}", file=sys.stderr, flush=True)
    return 130


def _budget(args) -> None:
    """``--max-seconds``: stop at the first safe point after it (``interrupt.set_deadline``)."""
    if args.max_seconds is not None:
        if not args.max_seconds > 0:
            raise UsageError(f"max-seconds: must be a positive number of seconds, got {args.max_seconds}")
        interrupt.set_deadline(args.max_seconds, since=_STARTED)


def _budget_spent(args) -> int:
    print(f"quadarm: stopped after --max-seconds {args.max_seconds:g}: the finished work is kept under {args.out}; "
          f"rerun the same command to go on", file=sys.stderr, flush=True)
    return EXIT_BUDGET


def _join(args) -> None:
    """Several processes: join the runtime (deadlines from the flags, the environment, the spec),
    then watch the others (``sweep.hosts``: a failure anywhere ends every process with its line)."""
    from mjx_quadarm.sweep import deadlines, hosts

    try:
        dl = deadlines.resolve(args.spec, {f: getattr(args, f) for f in deadlines.FIELDS})
        hosts.init_distributed(args.coordinator, args.num_processes, args.process_id, args.cluster, dl)
    except SpecError as e:
        raise UsageError(str(e)) from None
    hosts.watch(args.out)


def _cmd_sweep(args) -> int:
    from mjx_quadarm import commands
    from mjx_quadarm.sweep import engine
    from mjx_quadarm.sweep.store import MANIFEST

    if _multi_process(args):  # process 0 owns the folder, the others wait for it (sweep.hosts)
        _join(args)
        _check_out(args)  # here, once every process has joined: a bad folder on any one reaches all
    _budget(args)
    engine.enable_compile_cache()
    interrupt.install(f"interrupted; finished chunks are kept under {args.out}; rerun the same command to resume")
    try:
        res = commands.sweep(args.spec, args.out, devices=args.devices, progress=not args.no_progress)
    except SpecError as e:
        raise UsageError(str(e)) from None
    except KeyboardInterrupt:
        return _interrupted()
    except BudgetSpent:
        return _budget_spent(args)
    rows = res.rows
    if res.n_computed == 0:
        print(f"nothing to do: all {res.n_rows} rollouts are already under {args.out}")
    else:
        rate = f", {res.n_computed / res.sim_time_s:.3g} rollouts/s and {res.steps / res.sim_time_s:.3g} steps/s " \
               f"while simulating" if res.sim_time_s > 0 else ""
        print(f"computed {res.n_computed} rollouts in {res.wall_time_s:.1f} s{rate}")
    print(format_table(summary(rows)))
    n_missing = res.n_rows - len(rows)
    print(f"\n{len(rows)} of {res.n_rows} rows under {args.out}/rows" + (f" ({n_missing} missing)" if n_missing else ""))
    if not rows.empty and "variant" in rows:  # a study ([variants]): its variants side by side
        from mjx_quadarm.analysis import fidelity

        names = list(dict.fromkeys(rows["variant"]))
        print("\nmax swing [deg], mean ± 95 % interval per variant\n")
        print("\n".join(fidelity.markdown_lines(fidelity.means_table(rows, "max_swing_deg", ".3g", names))))
        print(f"\nquadarm report {args.out} writes the study's REPORT.md")
    elif not rows.empty:
        import json

        from mjx_quadarm.analysis.tables import build_tables

        manifest = json.loads((Path(args.out) / MANIFEST).read_text())
        for t in build_tables(rows, manifest):
            print("\n" + t.markdown())
    return 0


def _cmd_tune(args) -> int:
    from mjx_quadarm import commands
    from mjx_quadarm.sweep import engine

    _budget(args)
    engine.enable_compile_cache()
    interrupt.install(f"interrupted; a finished tuning and finished chunks are kept under {args.out}; rerun the "
                      f"same command to resume")
    try:
        result, res, held, path = commands.tune(args.spec, args.out, progress=not args.no_progress,
                                                devices=args.devices)
    except (SpecError, ValueError) as e:
        raise UsageError(str(e)) from None
    except KeyboardInterrupt:
        return _interrupted()
    except BudgetSpent:
        return _budget_spent(args)
    info = result.info
    print((f"reused the tuning under {args.out}/tuning: " if result.reused else "tuned: ") +
          f"loss {info['loss_start']:.5g} -> {info['loss_best']:.5g} (weighting w{info.get('chosen', 0)}, step "
          f"{info['best_step']} of {info['tune']['steps']}), {info['seconds_per_step_median']:.2f} s per optimizer "
          f"step on {info['device']}")
    from mjx_quadarm.analysis.tuning import front_table, heldout_metrics

    if held is not None:
        print(format_table(front_table(result, held)))
        print()
    metrics, _ = heldout_metrics(res.rows)
    print(format_table(metrics))
    print(f"\nwrote {args.out}/tuning/gains.toml and {path}")
    return 0


def _cmd_codesign(args) -> int:
    from mjx_quadarm import commands
    from mjx_quadarm.sweep import engine

    _budget(args)
    engine.enable_compile_cache()
    interrupt.install(f"interrupted; finished starts and chunks are kept under {args.out}; rerun the same command "
                      f"to resume")
    try:
        info, path = commands.codesign(args.spec, args.out, progress=not args.no_progress, devices=args.devices)
    except (SpecError, ValueError) as e:
        raise UsageError(str(e)) from None
    except KeyboardInterrupt:
        return _interrupted()
    except BudgetSpent:
        return _budget_spent(args)
    import pandas as pd

    from mjx_quadarm.analysis.codesign import heldout_cells

    designs = pd.read_parquet(Path(args.out) / "designs.parquet")
    cells = heldout_cells(Path(args.out), designs)
    print(f"co-design: {len(designs)} starts on {info['device']}, {info['seconds_per_step_median']:.2f} s a step, "
          f"best start {info['chosen']}")
    if len(cells):
        print(format_table(cells[["start", "experiment", "points", "reduction", "max_swing_deg_uav",
                                  "max_swing_deg_coop", "exits", "pairs"]]))
    print(f"\nwrote {path}")
    return 0


def _cmd_sysid(args) -> int:
    from mjx_quadarm import commands
    from mjx_quadarm.core.errors import SpecError

    try:
        params, summary_df, per_dof, base = commands.sysid(args.spec, args.out,
                                                   progress=lambda m: print(m, file=sys.stderr, flush=True))
    except (SpecError, ValueError) as e:
        raise UsageError(str(e)) from None
    from mjx_quadarm.analysis.sysid import base_table, correlation_table

    print(format_table(base_table(base)))
    print()
    print(format_table(correlation_table(summary_df, per_dof)))
    print(f"\nalpha {summary_df['alpha'].mean():.3f}; wrote {args.out}/params.parquet, base_params.parquet, "
          f"summary.parquet, SYSID.md")
    return 0


def _load_dir(path):
    from mjx_quadarm import analysis

    try:
        return analysis.load(path)
    except ValueError as e:
        raise UsageError(str(e)) from None


def _cmd_tables(args) -> int:
    from mjx_quadarm.analysis.tables import build_tables, write_tables

    rows, manifest = _load_dir(args.dir)
    tables = build_tables(rows, manifest)
    if not tables:
        raise UsageError(f"dir: {args.dir} has no experiment named table5 ... table9")
    paths = write_tables(tables, args.out)
    for t in tables:
        print(t.markdown() + "\n")
    print(f"wrote {len(paths)} files under {args.out}")
    return 0


def _cmd_heatmaps(args) -> int:
    from mjx_quadarm.analysis import plots

    rows, _ = _load_dir(args.dir)
    paths = plots.heatmaps(rows, args.out) + plots.distributions(rows, args.out)
    for p in paths:
        print(p)
    return 0


def _cmd_render(args) -> int:
    from mjx_quadarm.analysis.render import render_run

    try:
        w, h = (int(x) for x in args.size.lower().split("x"))
        if not (16 <= w <= 4096 and 16 <= h <= 4096):
            raise ValueError
    except ValueError:
        raise UsageError(f"size: {args.size!r} is not WIDTHxHEIGHT in pixels (16 to 4096)") from None
    if not args.fps > 0 or (args.seconds is not None and not args.seconds > 0):
        raise UsageError("fps: frames per second and --seconds must be positive")
    frames = None if args.seconds is None else max(int(args.seconds * args.fps), 1)
    options = dict(fps=args.fps, width=w, height=h, max_frames=frames)
    if args.row and len(args.dirs) != 1:
        raise UsageError(f"row: --row takes one sweep folder, got {len(args.dirs)} folders")
    try:
        if args.row:
            from mjx_quadarm.analysis.render import render_rows

            paths = render_rows(args.dirs[0], args.row, args.out, **options)
        else:
            paths = render_run(args.dirs, args.out, **options)
    except ValueError as e:
        raise UsageError(str(e)) from None
    print("wrote " + ", ".join(str(p) for p in paths))
    if not any(p.suffix == ".mp4" for p in paths):
        print('no MP4: its writer is not installed (pip install -e ".[video]": imageio and its ffmpeg)')
    return 0


def _cmd_report(args) -> int:
    from mjx_quadarm.analysis.compare import comparison
    from mjx_quadarm.analysis.report import write_report

    from mjx_quadarm.analysis import fidelity

    if fidelity.is_study(args.dir):  # a sweep of a spec with [variants]
        print(f"wrote {fidelity.write_study_report(args.dir)}")
        return 0
    _load_dir(args.dir)
    extra = None
    if args.compare:
        _load_dir(args.compare)
        extra = comparison(args.dir, args.compare)
    print(f"wrote {write_report(args.dir, extra_claims=extra)}")
    return 0


def _cmd_bench(args) -> int:
    from mjx_quadarm.bench import command

    try:
        return command.run(args)
    except SpecError as e:
        raise UsageError(str(e)) from None


def _max_seconds(p) -> None:
    p.add_argument("--max-seconds", type=float, default=None,
                   help="time budget [s]: stop after the optimizer step or chunk under way once it is spent, keeping "
                        "the work (exit 75; rerun the same command to go on)")


def build_parser() -> argparse.ArgumentParser:
    from mjx_quadarm import __version__

    parser = _Parser(prog="quadarm", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"mjx_quadarm {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("info", help="print what a run will use: jax, its backend and devices, the MuJoCo release, "
                                    "the compilation cache")
    p.set_defaults(func=_cmd_info)

    p = sub.add_parser("validate", help="check the analytic model and the plants against MuJoCo")
    p.add_argument("--only", help="comma-separated subset of checks (default: all)")
    p.set_defaults(func=_cmd_validate)

    p = sub.add_parser("run", help="simulate one vehicle in one scenario and write metrics, time series, figure")
    p.add_argument("--scenario", required=True, help="step | figure8 | square | accel_brake")
    p.add_argument("--controller", required=True, help="pd | mcg | tuned (the mcg law with --gains)")
    p.add_argument("--mode", default=None, help="swing compensation of mcg: none | arm | uav | coop (default none; "
                                                "tuned: the gains file's mode)")
    p.add_argument("--gains", default=None, help="gains TOML for --controller tuned (quadarm tune writes one)")
    p.add_argument("--estimator", default="none", help="none | rls (payload-mass RLS feeding the mcg law's model)")
    p.add_argument("--rls-acceleration", default="rates",
                   help="the RLS's q_ddot: rates (rate differences) | positions (position second differences)")
    p.add_argument("--sysid", default=None, help="a quadarm sysid folder: fly its Monte-Carlo vehicle --seed")
    p.add_argument("--model", default="nominal", help="the controller's model: nominal | identified | hybrid "
                                                      "(identified and hybrid need --sysid)")
    p.add_argument("--seed", type=int, default=0, help="Monte-Carlo vehicle of --sysid (default 0)")
    p.add_argument("--k-coup", type=float, default=1.0, help="coupling gain in [0, 1] (mcg, mode != none)")
    p.add_argument("--mass", type=float, required=True, help="payload mass m_p [kg]")
    p.add_argument("--length", type=float, required=True, help="cable length l_p [m]")
    p.add_argument("--speed", type=float, default=None, help="path or cruise speed [m/s] (default per scenario)")
    p.add_argument("--plant", default="tendon", help="tendon | rigid | model (the 10-DOF model itself) | mjcf (your "
                                                     "own MJCF, with --plant-config) | any registered plant")
    p.add_argument("--plant-config", default=None,
                   help="TOML file whose [plant] table configures the plant, as in a sweep spec (the mjcf plant: "
                        "mjcf = \"vehicle.xml\" and [plant.map]; a sweep spec of that plant works as it is)")
    p.add_argument("--horizon", type=float, default=None,
                   help="stop after this many seconds [s] (default: the end of the evaluation window)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--no-plot", action="store_true", help="skip run.png")
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser("sweep", help="run (or resume) a TOML sweep spec into a Parquet dataset")
    p.add_argument("spec", help="sweep spec (TOML), e.g. sweeps/quick.toml")
    p.add_argument("--out", required=True, help="output folder (rerun the same command to resume)")
    p.add_argument("--devices", type=int, default=None, help="use the first N local devices (default: all)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--coordinator", default=None, help="multi-host: address host:port of process 0")
    p.add_argument("--num-processes", type=int, default=None, help="multi-host: number of processes")
    p.add_argument("--process-id", type=int, default=None, help="multi-host: this process's index")
    p.add_argument("--cluster", action="store_true",
                   help="multi-host: take the processes from JAX's cluster detection (SLURM, Open MPI, Kubernetes)")
    p.add_argument("--heartbeat-timeout", dest="heartbeat_timeout_s", default=None,
                   help="multi-host: a process silent this long [s] counts as dead (default 20; sweep.deadlines)")
    p.add_argument("--init-timeout", dest="init_timeout_s", default=None,
                   help="multi-host: every process must join within this [s] (default 300)")
    p.add_argument("--wait-timeout", dest="wait_timeout_s", default=None,
                   help="multi-host: the longest a process waits for another at one step [s] (default 86400)")
    _max_seconds(p)
    p.set_defaults(func=_cmd_sweep)

    p = sub.add_parser("tune", help="tune the mcg gains by gradient descent through MJX rollouts, then evaluate "
                                    "them on the spec's held-out experiments")
    p.add_argument("spec", help="spec with a [tune] section, e.g. sweeps/tune.toml")
    p.add_argument("--out", required=True, help="output folder (rerun the same command to resume)")
    p.add_argument("--devices", type=int, default=None, help="evaluation sweep: use the first N local devices")
    p.add_argument("--no-progress", action="store_true", help="no progress bars (a log line per step and chunk)")
    _max_seconds(p)
    p.set_defaults(func=_cmd_tune)

    p = sub.add_parser("codesign", help="co-design by gradient: the arm, the torque limit and both swing modes' gains "
                                        "trained together, then held out on the spec's plant")
    p.add_argument("spec", help="spec with a [codesign] section, e.g. sweeps/codesign.toml")
    p.add_argument("--out", required=True, help="output folder (rerun the same command to resume)")
    p.add_argument("--devices", type=int, default=None, help="held-out sweeps: use the first N local devices")
    p.add_argument("--no-progress", action="store_true", help="no progress bars (a log line per step and chunk)")
    _max_seconds(p)
    p.set_defaults(func=_cmd_codesign)

    p = sub.add_parser("sysid", help="identify the model's masses and inertias from excitation flights (eq. 38) and "
                                     "fuse them with the theory (eqs. 39-42)")
    p.add_argument("spec", help="sysid spec (TOML), e.g. sweeps/sysid.toml")
    p.add_argument("--out", required=True, help="output folder")
    p.set_defaults(func=_cmd_sysid)

    p = sub.add_parser("tables", help="rebuild the paper's Tables 5-9 from a sweep folder (Markdown and CSV)")
    p.add_argument("dir", help="sweep folder (the --out of quadarm sweep)")
    p.add_argument("--out", required=True, help="output folder for table*.md and table*.csv")
    p.set_defaults(func=_cmd_tables)

    p = sub.add_parser("render", help="a flight (quadarm run folders, side by side) rendered by MuJoCo to a GIF and PNG")
    p.add_argument("dirs", nargs="+", help="quadarm run folders (several: side by side, one clock), or one sweep "
                                           "folder with --row")
    p.add_argument("--row", type=int, action="append", default=None,
                   help="a row of the sweep folder DIR, flown again as the sweep flew it (its Monte-Carlo vehicle, "
                        "noise, gains); repeat it for rows side by side")
    p.add_argument("--out", required=True, help="output folder: flight.gif, its middle frame flight.png, flight.mp4")
    p.add_argument("--fps", type=float, default=20.0, help="frames per simulated second (default 20)")
    p.add_argument("--seconds", type=float, default=None, help="render only the first this many seconds")
    p.add_argument("--size", default="480x360", help="width x height of each panel in pixels (default 480x360)")
    p.set_defaults(func=_cmd_render)

    p = sub.add_parser("heatmaps", help="robustness heatmaps and Monte-Carlo distributions of a sweep folder (PNG)")
    p.add_argument("dir", help="sweep folder")
    p.add_argument("--out", required=True, help="output folder for the PNG files")
    p.set_defaults(func=_cmd_heatmaps)

    p = sub.add_parser("report", help="write DIR/REPORT.md: tables, figures, the paper's claims against our numbers")
    p.add_argument("dir", help="sweep folder")
    p.add_argument("--compare", default=None,
                   help="another sweep folder: its claims beside these (do more seeds change the conclusions?)")
    p.set_defaults(func=_cmd_report)

    p = sub.add_parser("bench", help="closed-loop steps/s vs batch size, physics-only MJX and a MuJoCo-C CPU baseline")
    from mjx_quadarm.bench.command import add_arguments

    add_arguments(p)
    p.set_defaults(func=_cmd_bench)
    return parser


def _multi_process(args) -> bool:
    from mjx_quadarm.sweep import hosts

    return hosts.requested(args.coordinator, args.num_processes, args.process_id, args.cluster)


def _check_out(args) -> None:
    """Every output folder, before any compute."""
    if getattr(args, "out", None):
        try:
            check_writable(args.out)
        except ValueError as e:
            raise UsageError(str(e)) from None


def main(argv: list[str] | None = None) -> int:
    import mjx_quadarm

    mjx_quadarm.set_cpu_flags()  # where a run starts, before JAX does (SPEC section 9)
    os.environ.setdefault("MUJOCO_GL", "egl")  # quadarm render's offscreen OpenGL, before MuJoCo picks one
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        check_mujoco_pair()
    except MujocoPairError as e:
        print(f"quadarm: error: {e}", file=sys.stderr)
        return EXIT_SPEC
    rc, message = 1, None
    try:
        if args.func is _cmd_sweep and _multi_process(args):
            if not supervisor.is_worker():  # the runtime may abort a process: a supervisor says why
                return supervisor.supervise(None if argv is None else list(argv), args.out)
            supervisor.become_worker()  # the folder is checked once every process has joined (_cmd_sweep)
        else:
            _check_out(args)
        rc = args.func(args)
        message = None if rc == 0 else {130: "interrupted (Ctrl-C)", EXIT_BUDGET: "stopped by --max-seconds"}.get(
            rc, f"exit status {rc}")
        return rc
    except UsageError as e:
        rc, message = EXIT_SPEC, str(e)
        print(f"quadarm: error: {e}", file=sys.stderr)
        return rc
    except RunFailure as e:
        from mjx_quadarm.sweep.hosts import PeerFailed

        rc, message = e.exit_code, (None if isinstance(e, PeerFailed) else str(e))
        print(f"quadarm: error: {e}", file=sys.stderr)
        return rc
    except KeyboardInterrupt:  # a Ctrl-C outside the long subcommands
        rc, message = 130, "interrupted (Ctrl-C)"
        return _interrupted()
    except BaseException as e:
        if supervisor.is_worker() and _joined():  # an unexpected error: its traceback, then tell the others
            import traceback

            traceback.print_exc()
            _leave_processes(1, f"{type(e).__name__}: {e}".splitlines()[0][:500])
        raise
    finally:
        interrupt.restore()
        if rc != 0 and supervisor.is_worker() and _joined():
            _leave_processes(rc, message)


def _joined() -> bool:
    from mjx_quadarm.sweep import hosts

    return hosts.joined()


def _leave_processes(rc: int, message: str | None) -> None:
    """A joined worker that fails tells the others and leaves (``sweep.hosts.leave``: never returns)."""
    from mjx_quadarm.sweep import hosts

    hosts.leave(rc, message)


def console_main() -> None:
    """The ``quadarm`` program: ``main``, then exit; after a Ctrl-C without interpreter teardown
    (``interrupt``: XLA's threads may still run, and tearing down under them can segfault)."""
    rc = main()
    if rc == 130:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(130)
    sys.exit(rc)


if __name__ == "__main__":
    console_main()
