"""``quadarm bench --scaling``: one fixed sweep run by several process and device layouts, side by side.

Each layout ``PxD`` is ``P`` processes of ``quadarm sweep`` on 127.0.0.1 (JAX's distributed
runtime, ``sweep.hosts``) with ``D`` XLA CPU devices each, on a fresh folder, one layout after the
other, nothing else running; ``gpu`` is one process on the machine's default accelerator. The
compile cache is off, so every layout compiles its own program, as a first run would. Recorded
per layout: the whole command's wall time (start-up and compiling included), the longest
compile and the longest simulating time over its processes, and rollouts/s and vehicle-steps/s
over the wall time and over the simulating time. Results go to ``OUT/scaling.parquet`` and
``OUT/scaling.png`` (written after every layout).
"""

from __future__ import annotations

import os
import re
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

from mjx_quadarm import usable_cores
from mjx_quadarm.core.errors import SpecError
from mjx_quadarm.sweep.run_log import read_log

DEFAULT_SPEC = "sweeps/scaling.toml"


def default_layouts() -> list[str]:
    """1x1, 1xN, Nx1 for the N usable cores (1x1, 1x2, 2x1 on 2 cores), and ``gpu`` if there is one."""
    import jax

    n = usable_cores()
    out = ["1x1"] + ([f"1x{n}", f"{n}x1"] if n > 1 else [])
    if jax.default_backend() != "cpu":
        out.append("gpu")
    return out


def parse_layout(text: str) -> tuple[int, int] | None:
    """``"PxD"`` -> ``(P, D)``; ``"gpu"`` -> None; else ``SpecError`` naming the field."""
    if text == "gpu":
        return None
    m = re.fullmatch(r"(\d+)x(\d+)", text)
    if not m or int(m.group(1)) < 1 or int(m.group(2)) < 1:
        raise SpecError(f"layouts: {text!r} is not PxD (processes x devices, e.g. 2x1) or gpu")
    return int(m.group(1)), int(m.group(2))


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_layout(spec: str | Path, layout: str, folder: Path) -> dict:
    """Run ``spec`` into ``folder`` with one layout; the figures of ``scaling``'s table."""
    pd_ = parse_layout(layout)
    n_proc, n_dev = (1, 1) if pd_ is None else pd_
    env = {k: v for k, v in os.environ.items() if not k.startswith("QUADARM_")}
    env.update(QUADARM_CACHE_DIR="", PYTHONUNBUFFERED="1")
    if pd_ is not None:
        env.update(JAX_PLATFORMS="cpu",
                   XLA_FLAGS=f"--xla_force_host_platform_device_count={n_dev} --xla_cpu_multi_thread_eigen=false")
    port = _free_port()
    procs = []
    t0 = time.perf_counter()
    for i in range(n_proc):
        cmd = [sys.executable, "-m", "mjx_quadarm.cli", "sweep", str(spec), "--out", str(folder), "--no-progress"]
        if n_proc > 1:
            cmd += ["--coordinator", f"127.0.0.1:{port}", "--num-processes", str(n_proc), "--process-id", str(i)]
        procs.append(subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
    outs = [p.communicate() for p in procs]
    wall = time.perf_counter() - t0
    for p, (_, err) in zip(procs, outs):
        if p.returncode != 0:
            raise RuntimeError(f"layout {layout}: a process exited {p.returncode}: {err.strip()[-500:]}")
    events = read_log(folder)  # the sweep folder's run_log.jsonl: every process's events
    compile_s = max((e["seconds"] for e in events if e["event"] == "compiled" and e["new"]), default=np.nan)
    n_rollouts = sum(e["rollouts_computed"] for e in events if e["event"] == "finished")
    rows = pd.read_parquet(folder / "rows")
    n_steps = float(rows["n_steps"].sum())
    per_chunk = rows.groupby("chunk")["chunk_wall_time_s"].first()  # process i ran the chunks c % P == i
    sim_s = float(per_chunk.groupby(per_chunk.index % n_proc).sum().max())
    return {"layout": layout, "processes": n_proc, "devices_per_process": n_dev if pd_ is not None else 1,
            "platform": "gpu" if pd_ is None else "cpu", "rollouts": len(rows), "rollouts_computed": n_rollouts,
            "vehicle_steps": n_steps, "wall_s": wall, "compile_s": compile_s, "simulating_s": sim_s,
            "rollouts_per_s_wall": len(rows) / wall, "steps_per_s_wall": n_steps / wall,
            "rollouts_per_s_simulating": len(rows) / sim_s, "steps_per_s_simulating": n_steps / sim_s}


def scaling(spec: str | Path = DEFAULT_SPEC, layouts=None, out: str | Path = "results/bench", progress=print):
    """Python API of ``quadarm bench --scaling``: the table (a DataFrame); see the module docstring."""
    import jax

    layouts = list(layouts or default_layouts())
    for lay in layouts:
        parse_layout(lay)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    common = {"spec": str(spec), "cpu": _cpu(), "n_cpu": os.cpu_count(), "usable_cores": usable_cores(),
              "jax_version": jax.__version__, "date": time.strftime("%Y-%m-%d %H:%M:%S")}
    records = []
    with tempfile.TemporaryDirectory(prefix="quadarm-scaling-") as tmp:
        for lay in layouts:
            rec = {**common, **run_layout(spec, lay, Path(tmp) / lay)}
            records.append(rec)
            progress(f"scaling {lay:>6s}: wall {rec['wall_s']:.1f} s (compile {rec['compile_s']:.1f} s, simulating "
                     f"{rec['simulating_s']:.1f} s), {rec['rollouts_per_s_wall']:.3g} rollouts/s and "
                     f"{rec['steps_per_s_wall']:.3g} steps/s over the wall time, {rec['steps_per_s_simulating']:.3g} "
                     f"steps/s while simulating")
            df = pd.DataFrame(records)
            df.to_parquet(out / "scaling.parquet", index=False)
            plot_scaling(df, out / "scaling.png")
    return pd.DataFrame(records)


def _cpu() -> str:
    from mjx_quadarm.core.environment import cpu_model

    return cpu_model()


def plot_scaling(df, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
    x = np.arange(len(df))
    ax[0].bar(x - 0.2, df["steps_per_s_wall"], 0.4, label="over the wall time")
    ax[0].bar(x + 0.2, df["steps_per_s_simulating"], 0.4, label="while simulating")
    ax[0].set_ylabel("vehicle-steps / s")
    ax[1].bar(x - 0.2, df["compile_s"], 0.4, label="compile (longest process)")
    ax[1].bar(x + 0.2, df["simulating_s"], 0.4, label="simulating (longest process)")
    ax[1].set_ylabel("s")
    for a in ax:
        a.set_xticks(x, df["layout"])
        a.set_xlabel("processes x devices")
        a.legend(fontsize=8)
    fig.suptitle(f"{df['spec'].iloc[0]} on {df['cpu'].iloc[0]} ({df['usable_cores'].iloc[0]} cores)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
