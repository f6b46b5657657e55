"""One closed-loop run with its metrics row, decimated time series and figure (``quadarm run``)."""

from __future__ import annotations

import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from mjx_quadarm.control.estimation import ACCELERATIONS
from mjx_quadarm.control.gains_file import read_gains
from mjx_quadarm.control.laws import VARIANTS, check_mode, default_gains, law_of
from mjx_quadarm.core.numerics import precise
from mjx_quadarm.core.outdir import check_writable
from mjx_quadarm.core.spec_fields import read_toml
from mjx_quadarm.core.provenance import provenance, write_parquet_atomic
from mjx_quadarm.loop import metrics, montecarlo as mcarlo, scenarios as traj
from mjx_quadarm.loop.columns import Q_NAMES, U_NAMES, true_param_columns
from mjx_quadarm.loop.montecarlo import Perturbation
from mjx_quadarm.loop.rollout import default_extras, make_rollout, n_steps_for
from mjx_quadarm.model.kinematics import swing_angle
from mjx_quadarm.model.limits import L_P_MAX
from mjx_quadarm.model import limits
from mjx_quadarm.model.params import nominal_params, scale_vehicle, thrust_bounds
from mjx_quadarm.plant.registry import PLANTS, default_plants, make_plant
from mjx_quadarm.sysid.pipeline import load_models

RECORD_EVERY = 10  # steps between time-series samples (100 Hz at dt = 1 ms)


def _choice(field: str, value, enum):
    try:
        return enum(value)
    except ValueError:
        raise ValueError(f"{field}: unknown value {value!r}; choose from {', '.join(e.value for e in enum)}") from None


def read_plant_config(plant: str, path: str | Path | None):
    """The plant's config from the ``[plant]`` table (and the plant's ``[sweep]`` keys) of the TOML file
    ``path``, its files read; the plant's defaults without a file. ``ValueError`` naming the field."""
    entry = PLANTS.get(plant)
    if path is None:
        return entry.config()
    path = Path(path)
    doc = read_toml(path, "plant-config")
    table, sweep_table = doc.get("plant", {}), doc.get("sweep", {})
    if not isinstance(table, dict) or not isinstance(sweep_table, dict):
        raise ValueError(f"plant-config: {path}: [plant] and [sweep] must be tables")
    sweep_keys = {k: v for k, v in sweep_table.items() if k in entry.config.SWEEP_KEYS}
    return entry.config.from_spec(table, sweep_keys, str(path), plant).load()


def check_run_inputs(scenario, controller, mode, k_coup, mass, length, speed, plant, has_config: bool = False):
    """Validate user inputs; raise ``ValueError`` naming the first bad field."""
    traj.SCENARIOS.get(scenario)
    law_of(controller)
    check_mode(controller, mode)
    if plant not in PLANTS:
        raise ValueError(f"plant: unknown plant {plant!r}; choose from {', '.join(PLANTS.names())}")
    if plant not in default_plants() and not has_config:
        raise ValueError(f"plant: the {plant!r} plant needs --plant-config (a TOML file with its [plant] table, "
                         f"as in a sweep spec)")
    for name, val in (("k-coup", k_coup), ("mass", mass), ("length", length)):
        if not np.isfinite(val):
            raise ValueError(f"{name}: must be a finite number, got {val}")
    if not 0.0 <= k_coup <= 1.0:
        raise ValueError(f"k-coup: must be in [0, 1], got {k_coup}")
    if mass <= 0:
        raise ValueError(f"mass: payload mass must be positive, got {mass} kg")
    if length <= 0:
        raise ValueError(f"length: cable length must be positive, got {length} m")
    if length > L_P_MAX:
        raise ValueError(f"length: cable length {length:g} m is longer than the {L_P_MAX:g} m the model is meant for")
    p = nominal_params(mass, length)
    f_hi = float(thrust_bounds(p.vehicle, p.actuator)[1])
    if p.vehicle.m_total * p.vehicle.g >= f_hi:
        raise ValueError(f"mass: {mass} kg payload is too heavy to hover with at most {f_hi:.1f} N of thrust")
    if speed is not None:
        limits.speed(speed, "speed")
    return scenario, controller, mode, plant


def row_k_coup(controller: str, mode: str, k_coup: float) -> float:
    """The ``k_coup`` a run's row records: 0 where the law has no coupling (``pd``, ``mcg/none``),
    as in a sweep's rows; a ``tuned`` run keeps its gains file's."""
    return 0.0 if (mode == "none" and controller not in VARIANTS) else float(k_coup)


def resolve_gains(controller: str, mode: str | None, k_coup: float, gains_path: str | Path | None):
    """``(gains, mode, k_coup)`` of a run: Table 4's, or a gains TOML's for the ``tuned`` variant.

    ``mode`` ``None`` means ``none`` (pd, mcg) or the gains file's mode (tuned); a ``tuned`` run
    takes its ``k_coup`` from the file.
    """
    law_of(controller)
    if mode is not None and (not isinstance(mode, str) or not mode):
        raise ValueError(f"mode: must be a swing mode name, got {mode!r}")
    if controller in VARIANTS:
        if gains_path is None:
            raise ValueError(f"gains: the {controller!r} controller needs a gains file (--gains, written by quadarm tune)")
        gains, file_mode = read_gains(gains_path)
        return gains, file_mode if mode is None else mode, float(gains.k_coup)
    if gains_path is not None:
        raise ValueError(f"gains: only the 'tuned' controller reads a gains file, not {controller!r}")
    return None, "none" if mode is None else mode, k_coup


def run(scenario: str, controller: str, mode: str | None = "none", k_coup: float = 1.0, mass: float = 0.24,
        length: float = 1.15, speed: float | None = None, plant: str = "tendon", out: str | Path | None = None,
        seed: int = 0, plot: bool = True, horizon_s: float | None = None, gains: str | Path | None = None,
        estimator: str = "none", model: str = "nominal", sysid: str | Path | None = None,
        rls_acceleration: str = "rates", plant_config: str | Path | None = None):
    """Python API of ``quadarm run``: simulate one vehicle and return ``(metrics_row, timeseries)``.

    Writes ``out/metrics.parquet`` (one row, SPEC section 8 columns), ``out/timeseries.parquet``
    (100 Hz), ``out/plant.json`` (the plant and its config file: ``quadarm render`` rebuilds it) and
    ``out/run.png`` when ``out`` is given. ``speed`` defaults per scenario
    (``scenarios.default_speed``). ``k_coup`` has no effect in mode ``none``. ``horizon_s``
    stops the run early (default: the end of the scenario's evaluation window, which it then cuts).
    ``controller="tuned"`` with ``gains`` (a gains TOML from ``quadarm tune``) runs the mcg law
    with those gains and their ``k_coup``; ``mode=None`` then means the file's mode.
    ``estimator="rls"``: the payload-mass RLS in the loop (mcg law; its estimate is the time
    series ``mp_hat``). ``sysid``: a ``quadarm sysid`` folder; the plant is then that folder's
    Monte-Carlo vehicle ``seed`` (perturbed as in a sweep) and ``model`` (``nominal``,
    ``identified`` or ``hybrid``) is the controller's model of it. ``rls_acceleration``: the RLS's
    ``q_ddot`` from rate differences (``rates``) or position second differences (``positions``).
    ``plant``: any registered plant; ``plant_config``: a TOML file whose ``[plant]`` table (and the
    ``[sweep]`` keys the plant reads) configures it, as in a sweep spec (paths relative to that
    file): the ``mjcf`` plant needs one (its file and map), the others take their defaults without.
    """
    tuned_gains, mode, k_coup = resolve_gains(controller, mode, k_coup, gains)
    scenario, controller, mode, plant_kind = check_run_inputs(scenario, controller, mode, k_coup, mass, length,
                                                              speed, plant, plant_config is not None)
    config = read_plant_config(plant_kind, plant_config)
    if estimator not in ("none", "rls"):
        raise ValueError(f"estimator: unknown estimator {estimator!r}; choose from none, rls")
    if estimator == "rls" and not law_of(controller).estimator:
        raise ValueError(f"estimator: the rls estimator feeds the mcg law's model; controller {controller!r} does not "
                         f"use it")
    if rls_acceleration not in ACCELERATIONS:
        raise ValueError(f"rls-acceleration: unknown value {rls_acceleration!r}; choose from {', '.join(ACCELERATIONS)}")
    if model not in ("nominal", "identified", "hybrid"):
        raise ValueError(f"model: unknown model {model!r}; choose from nominal, identified, hybrid")
    if model != "nominal" and sysid is None:
        raise ValueError(f"model: {model!r} needs --sysid (a quadarm sysid folder)")
    if out is not None:
        check_writable(out)  # before the simulation, not after it
    k_coup = row_k_coup(controller, mode, k_coup)
    t_start = time.perf_counter()
    params = nominal_params(mass, length)
    ctrl_model = params.vehicle
    if sysid is not None:
        models = load_models(sysid)
        if model != "nominal" and (int(seed), model) not in models.factors:
            raise ValueError(f"seed: {seed} was not identified in {sysid}")
        f32 = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float32), params.vehicle)
        truth = mcarlo.vehicle_for(models.base_seed, int(seed), f32, Perturbation(*models.perturbation),
                                   mcarlo.Gust()).true
        params = params._replace(vehicle=jax.tree_util.tree_map(np.asarray, truth))
        if model != "nominal":
            ctrl_model = jax.tree_util.tree_map(np.asarray, scale_vehicle(f32, models.model_factors(int(seed), model)))
    sp = traj.make_params(scenario, speed)
    gains = tuned_gains if tuned_gains is not None else default_gains(controller, k_coup)
    window = effective_window(scenario, sp, horizon_s)
    n_active = n_steps_for(window[1], params.actuator.dt)
    n = n_active + (-n_active) % RECORD_EVERY
    plant_obj = make_plant(plant_kind, params, config=config)
    roll = jax.jit(make_rollout(plant_obj, controller, mode, scenario, n, record_every=RECORD_EVERY,
                                estimator=estimator))
    extras = default_extras(n_active)
    extras = extras._replace(rls=extras.rls._replace(acceleration=jnp.asarray(ACCELERATIONS.index(rls_acceleration),
                                                                              jnp.int32)))
    with precise():  # traced at this first call
        mc, samples = jax.device_get(roll(params, ctrl_model, gains, sp, extras))
    row = metrics.finalize(scenario, mc, window, params.actuator.dt)
    inputs = {
        "scenario": scenario, "controller": controller, "mode": mode,
        "k_coup": float(k_coup), "m_p": float(mass), "l_p": float(length), "speed": float(sp.speed),
        "accel": float(sp.accel), "seed": int(seed), "plant": plant_kind, "model": model,
        "estimator": estimator, "rls_acceleration": rls_acceleration if estimator == "rls" else "",
        "n_steps": int(n_active), "horizon_s": float(window[1]),
    }
    ts = timeseries_frame(samples)
    wall = time.perf_counter() - t_start
    full = {**inputs, **true_param_columns(params), **row, **provenance(inputs, wall)}
    if out is not None:
        out = Path(out)
        write_parquet_atomic(pd.DataFrame([full]), out / "metrics.parquet")
        write_parquet_atomic(ts, out / "timeseries.parquet")
        write_plant_file(out, plant_kind, plant_config)
        if plot:
            title = (f"{scenario}: {controller}/{mode}, k_coup={k_coup:g}, m_p={mass:g} kg, "
                     f"l_p={length:g} m, v={sp.speed:.3g} m/s, {plant_kind} plant — status {row['status']}")
            plot_run(ts, title, out / "run.png")
    return full, ts


PLANT_FILE = "plant.json"  # a run folder's plant and its config file, for what draws it again (quadarm render)


def write_plant_file(out: Path, plant: str, plant_config: str | Path | None) -> Path:
    """``out/plant.json``: the plant's name and its config file's absolute path (``None``: the defaults)."""
    path = Path(out) / PLANT_FILE
    config = None if plant_config is None else str(Path(plant_config).resolve())
    path.write_text(json.dumps({"plant": str(plant), "plant_config": config}) + "\n")
    return path


def read_plant_file(out: Path):
    """The plant a run folder flew, built from ``plant.json`` (``None`` when the folder has none)."""
    path = Path(out) / PLANT_FILE
    if not path.is_file():
        return None
    doc = json.loads(path.read_text())
    return doc["plant"], read_plant_config(doc["plant"], doc["plant_config"])


def effective_window(scenario, sp, horizon_s: float | None = None):
    """The evaluation window ``(t0, t1)`` [s], cut at ``horizon_s`` when that ends the run earlier."""
    t0, t1 = (float(x) for x in traj.window(scenario, sp))
    if horizon_s is not None:
        if not horizon_s > t0:
            raise ValueError(f"horizon: {horizon_s} s ends before the evaluation window starts at {t0:g} s")
        if horizon_s > t1 + 1e-9:
            raise ValueError(f"horizon: {horizon_s} s is past the end of the {scenario} scenario ({t1:g} s)")
        t1 = float(horizon_s)
    return t0, t1


def timeseries_frame(samples):
    """Decimated samples (``closed_loop.Sample`` of stacked arrays) as a flat DataFrame."""
    q, qd = np.asarray(samples.q), np.asarray(samples.qd)
    cols = {"t": np.asarray(samples.t)}
    cols.update({k: q[:, i] for i, k in enumerate(Q_NAMES)})
    cols.update({f"{k}_dot": qd[:, i] for i, k in enumerate(Q_NAMES)})
    cols.update({f"{a}_ref": np.asarray(samples.p_ref)[:, i] for i, a in enumerate("xyz")})
    cols.update({f"{a}_payload": np.asarray(samples.p_payload)[:, i] for i, a in enumerate("xyz")})
    cols.update({k: np.asarray(samples.u)[:, i] for i, k in enumerate(U_NAMES)})
    cols.update({f"tau_a{i + 1}_applied": np.asarray(samples.tau_joint)[:, i] for i in range(2)})
    cols.update({f"omega_rotor{i}": np.asarray(samples.omega_rotor)[:, i] for i in range(4)})
    cols["cable_length"] = np.asarray(samples.cable_length)
    cols["swing_shaping"] = np.asarray(samples.shaping)
    cols["swing_deg"] = np.degrees(np.asarray(swing_angle(q[:, 8], q[:, 9])))
    cols["mp_hat"] = np.asarray(samples.mp_hat)
    return pd.DataFrame(cols)


def plot_run(ts, title: str, path: str | Path) -> Path:
    """Six panels from a decimated time-series DataFrame: positions, payload path, tracking
    error, swing angles, arm angles and applied joint torques."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = ts["t"].to_numpy()
    fig, ax = plt.subplots(2, 3, figsize=(15, 8.5), constrained_layout=True)
    colors = ("tab:blue", "tab:orange", "tab:green")
    a = ax[0, 0]
    for c, k in zip(colors, ("x0", "y0", "z0")):
        a.plot(t, ts[k], color=c, label=f"{k[0]}")
        a.plot(t, ts[f"{k[0]}_ref"], color=c, ls="--", lw=1, label=f"{k[0]} ref")
    a.set(xlabel="time [s]", ylabel="UAV position [m]", title="(a) positions")
    a.legend(ncol=2, fontsize=8)
    a = ax[0, 1]
    a.plot(ts["x_ref"], ts["y_ref"], "k--", lw=1, label="reference")
    a.plot(ts["x0"], ts["y0"], color="tab:blue", label="UAV")
    a.plot(ts["x_payload"], ts["y_payload"], color="tab:red", lw=1, label="payload")
    a.set(xlabel="x [m]", ylabel="y [m]", title="(b) UAV and payload paths (top view)")
    a.set_aspect("equal", adjustable="datalim")
    a.legend(fontsize=8)
    a = ax[0, 2]
    err = np.sqrt((ts["x0"] - ts["x_ref"]) ** 2 + (ts["y0"] - ts["y_ref"]) ** 2 + (ts["z0"] - ts["z_ref"]) ** 2)
    a.plot(t, err, color="tab:blue")
    a.set(xlabel="time [s]", ylabel="|p0 - p0,d| [m]", title="(c) tracking error")
    a = ax[1, 0]
    a.plot(t, np.degrees(ts["theta_x"]), label="theta_x")
    a.plot(t, np.degrees(ts["theta_y"]), label="theta_y")
    a.plot(t, ts["swing_deg"], color="k", lw=1, label="total swing")
    a.set(xlabel="time [s]", ylabel="angle [deg]", title="(d) swing angles")
    a.legend(fontsize=8)
    a = ax[1, 1]
    a.plot(t, np.degrees(ts["alpha1"]), label="alpha1")
    a.plot(t, np.degrees(ts["alpha2"]), label="alpha2")
    a.set(xlabel="time [s]", ylabel="joint angle [deg]", title="(e) arm joint angles")
    a.legend(fontsize=8)
    a = ax[1, 2]
    a.plot(t, ts["tau_a1_applied"], label="joint 1")
    a.plot(t, ts["tau_a2_applied"], label="joint 2")
    a.set(xlabel="time [s]", ylabel="torque [N m]", title="(f) applied joint torques")
    a.legend(fontsize=8)
    for a in ax.flat:
        a.grid(alpha=0.3)
    fig.suptitle(title)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
