"""``quadarm bench``: its arguments and what it runs (``bench.throughput``; ``--scaling``: ``bench.scaling``).

Bad input raises ``core.errors.SpecError`` naming the argument (the command line prints it as one
line, exit status 2)."""

from __future__ import annotations

import argparse

from mjx_quadarm.analysis.summary import format_table
from mjx_quadarm.core.errors import SpecError


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The subcommand's arguments on its parser ``p``."""
    p.add_argument("--plants", default="tendon,rigid,model", help="comma-separated plants (default: tendon,rigid,model)")
    p.add_argument("--gradient", action="store_true",
                   help="also time the tuner's reverse-mode gradient (two windows of --gradient-steps per vehicle)")
    p.add_argument("--gradient-steps", type=int, default=200, help="steps per gradient window (default 200)")
    p.add_argument("--batches", default=None, help="comma-separated batch sizes (default: 1k..256k on GPU, 16,64,128 "
                                                   "on CPU)")
    p.add_argument("--steps", type=int, default=None, help="steps per timed rollout (default 1000 GPU, 200 CPU)")
    p.add_argument("--repeats", type=int, default=2, help="timed calls per point; the best is kept")
    p.add_argument("--controller", default="mcg", help="pd | mcg")
    p.add_argument("--mode", default="coop", help="swing mode of mcg (default coop)")
    p.add_argument("--cpu-batches", default=None, help="vehicles of the MuJoCo-C baseline (default 1024 GPU, 64 CPU)")
    p.add_argument("--cpu-steps", type=int, default=100, help="steps of the MuJoCo-C baseline")
    p.add_argument("--workers", type=int, default=None, help="baseline worker processes (default: one per core)")
    p.add_argument("--no-cpu-baseline", action="store_true", help="skip the MuJoCo-C baseline")
    p.add_argument("--proxies-only", action="store_true",
                   help="record the cost proxies of each step (flops, bytes, fusions per vehicle-step) without timing")
    p.add_argument("--scaling", action="store_true",
                   help="instead: one sweep (--scaling-spec) run by several process x device layouts, side by side "
                        "(scaling.parquet and .png)")
    p.add_argument("--scaling-spec", default="sweeps/scaling.toml",
                   help="the sweep of --scaling (default sweeps/scaling.toml: quick.toml in 4 chunks)")
    p.add_argument("--layouts", default=None,
                   help="layouts of --scaling: PxD (processes x CPU devices) or gpu, comma-separated "
                        "(default 1x1,1xN,Nx1 for N usable cores, and gpu if there is one)")
    p.add_argument("--proxy-batches", default=None,
                   help="comma-separated batches whose proxies are recorded (default: all on CPU, the smallest on GPU)")
    p.add_argument("--batching", default=None,
                   help="comma-separated batchings measured side by side: vmap, soa (default: both on GPU, vmap on CPU)")
    p.add_argument("--out", default="results/bench", help="output folder (default results/bench)")


def _ints(text: str, field: str) -> tuple[int, ...]:
    try:
        vals = tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise SpecError(f"{field}: expected comma-separated integers, got {text!r}") from None
    if not vals or any(v < 1 for v in vals):
        raise SpecError(f"{field}: expected positive integers, got {text!r}")
    return vals


def _scaling(args) -> int:
    """``--scaling``: one sweep run by several process x device layouts (``bench.scaling``)."""
    from mjx_quadarm.bench import scaling
    from mjx_quadarm.sweep.spec import load

    layouts = [x.strip() for x in args.layouts.split(",") if x.strip()] if args.layouts else None
    load(args.scaling_spec)  # a bad spec is one line here, not in every child
    for lay in layouts or []:
        scaling.parse_layout(lay)
    df = scaling.scaling(args.scaling_spec, layouts, args.out)
    cols = ["layout", "rollouts", "wall_s", "compile_s", "simulating_s", "rollouts_per_s_wall", "steps_per_s_wall",
            "steps_per_s_simulating"]
    print(format_table(df[cols]))
    print(f"wrote {args.out}/scaling.parquet, scaling.png")
    return 0


def run(args) -> int:
    """Run ``quadarm bench`` for its parsed arguments ``args``; its tables printed, its files under ``--out``."""
    from mjx_quadarm.bench import throughput as bench
    from mjx_quadarm.sweep.engine import enable_compile_cache
    from mjx_quadarm.control.laws import check_mode, law_of
    from mjx_quadarm.plant.registry import default_plants

    if args.scaling:
        return _scaling(args)

    plants = tuple(p.strip() for p in args.plants.split(",") if p.strip())
    for p in plants:
        known = default_plants()  # a user's MJCF is benched by its sweep
        if p not in known:
            raise SpecError(f"plants: unknown plant {p!r}; choose from {', '.join(known)}")
    try:
        law_of(args.controller)
        check_mode(args.controller, args.mode)
    except ValueError as e:
        raise SpecError(str(e)) from None
    batches = _ints(args.batches, "batches") if args.batches else None
    cpu_batches = _ints(args.cpu_batches, "cpu-batches") if args.cpu_batches else None
    proxy_batches = _ints(args.proxy_batches, "proxy-batches") if args.proxy_batches else None
    batchings = tuple(b.strip() for b in args.batching.split(",") if b.strip()) if args.batching else None
    from mjx_quadarm.sweep.program import BATCHINGS

    for b in batchings or ():
        if b not in BATCHINGS:
            raise SpecError(f"batching: unknown batching {b!r}; choose from {', '.join(BATCHINGS)}")
    for name in ("steps", "cpu_steps", "repeats", "workers", "gradient_steps"):
        v = getattr(args, name)
        if v is not None and v < 1:
            raise SpecError(f"{name.replace('_', '-')}: must be a positive integer, got {v}")
    enable_compile_cache()
    df = bench.bench(plants, batches, args.controller, args.mode, args.steps, args.repeats, not args.no_cpu_baseline,
                     cpu_batches, args.cpu_steps, args.workers, args.out, proxies_only=args.proxies_only,
                     proxy_batches=proxy_batches, gradient=args.gradient, gradient_steps=args.gradient_steps,
                     batchings=batchings)
    per_batch, best = bench.ratios(df)
    print(format_table(df[["kind", "plant", "batching", "batch", "n_steps", "steps_per_s", "us_per_step", "compile_s",
                           "trace_s", "workers"]]))
    print()
    print(format_table(bench.proxy_table(df)))
    print()
    print(format_table(per_batch))
    print()
    print(format_table(best))
    print(f"\n{df['device'].iloc[0]} | {df['cpu'].iloc[0]} ({df['n_cpu'].iloc[0]} cores) | wrote {args.out}")
    return 0
