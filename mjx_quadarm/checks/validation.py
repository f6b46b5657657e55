"""Model checks of the foundation: the analytic 10-DOF model against MuJoCo, and the plants.

Each check returns a ``Check(name, figure, bound, passed, detail)``; ``quadarm validate`` prints
them as a table, and ``tests/`` asserts the same functions. Comparisons with MuJoCo run in
float64 (``core.numerics.float64``: ``jax.enable_x64`` scoped to the check); plant-only checks run in the float32 that
sweeps use.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjx_quadarm.checks import plant_agreement
from mjx_quadarm.core.numerics import float64
from mjx_quadarm.model import dynamics as dyn, kinematics as kin
from mjx_quadarm.model.params import PlantParams, nominal_params, thrust_bounds
from mjx_quadarm.plant import actuators
from mjx_quadarm.plant.measurement import cable_length, payload_position
from mjx_quadarm.plant.mjx_plant import BuiltinPlant, hover_state


class Check(NamedTuple):
    name: str
    figure: float
    bound: float
    passed: bool
    detail: str


def _check(name, figure, bound, detail) -> Check:
    figure = float(figure)
    return Check(name, figure, float(bound), bool(np.isfinite(figure) and figure <= bound), detail)


def random_states(n: int, seed: int = 0, rate_scale: float = 0.5):
    """``n`` random 10-DOF states inside the working domain (Definition 1), as numpy (n, 10) arrays."""
    rng = np.random.default_rng(seed)
    q = np.zeros((n, 10))
    q[:, 0:3] = rng.uniform(-2.0, 2.0, (n, 3))
    q[:, 3:5] = rng.uniform(-np.pi / 6, np.pi / 6, (n, 2))
    q[:, 5] = rng.uniform(-np.pi, np.pi, n)
    q[:, 6] = rng.uniform(-np.pi, np.pi, n)
    q[:, 7] = rng.uniform(-np.pi / 3, np.pi / 3, n)
    # swing inside pi/3: |theta_x|, |theta_y| < 0.7 keeps arccos(cos tx cos ty) < 1.0 rad
    q[:, 8:10] = rng.uniform(-0.7, 0.7, (n, 2))
    qd = rate_scale * rng.normal(size=(n, 10))
    return q, qd


def _mujoco_M_G(plant: Plant, params: PlantParams, q):
    """MuJoCo C mass matrix and gravity (bias at zero velocity) at a 10-DOF configuration."""
    m = plant.mj_model
    d = mujoco.MjData(m)
    qpos, _ = plant.q10_to_mj(params, jnp.asarray(q), jnp.zeros(10))
    d.qpos[:] = np.asarray(qpos)
    mujoco.mj_forward(m, d)
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    return M, d.qfrc_bias.copy()


def check_mass_and_gravity(n: int = 20, seed: int = 0, model_vehicle=None) -> list[Check]:
    """``M_10 = J^T M_mj J`` and ``G_10 = J^T G_mj`` on the rigid plant, relative Frobenius error.

    ``model_vehicle`` (default: nominal) is what the analytic side uses; a wrong one must fail.
    """
    with float64():
        params = nominal_params()
        plant = BuiltinPlant("rigid", params)
        mv = params.vehicle if model_vehicle is None else model_vehicle
        M_fn = jax.jit(lambda q: dyn.mass_matrix(mv, q))
        G_fn = jax.jit(lambda q: dyn.gravity_vector(mv, q))
        J_fn = jax.jit(lambda q: plant.velocity_jacobian(params, q))
        errs_m, errs_g = [], []
        for q in random_states(n, seed)[0]:
            M_mj, G_mj = _mujoco_M_G(plant, params, q)
            J = np.asarray(J_fn(jnp.asarray(q)))
            M10, G10 = J.T @ M_mj @ J, J.T @ G_mj
            errs_m.append(np.linalg.norm(np.asarray(M_fn(jnp.asarray(q))) - M10) / np.linalg.norm(M10))
            errs_g.append(np.linalg.norm(np.asarray(G_fn(jnp.asarray(q))) - G10) / np.linalg.norm(G10))
    return [
        _check("mass_matrix_vs_mujoco", max(errs_m), 1e-6, f"max rel. Frobenius error over {n} configurations"),
        _check("gravity_vs_mujoco", max(errs_g), 1e-6, f"max rel. error over {n} configurations"),
    ]


def check_skew_symmetry(n: int = 20, seed: int = 1) -> Check:
    """``N = M_dot - 2C`` skew-symmetric: max |N + N^T| over random states."""
    with float64():
        v = nominal_params().vehicle

        @jax.jit
        def asym(q, qd):
            N = dyn.mass_matrix_dot(v, q, qd) - 2.0 * dyn.coriolis_matrix(v, q, qd)
            return jnp.max(jnp.abs(N + N.T))

        q, qd = random_states(n, seed, rate_scale=1.0)
        worst = max(float(asym(jnp.asarray(a), jnp.asarray(b))) for a, b in zip(q, qd))
    return _check("Mdot_minus_2C_skew", worst, 1e-8, f"max |N + N^T| over {n} states")


def check_energy(duration: float = 2.0, h: float = 1e-3, seed: int = 2) -> Check:
    """Energy of the unforced analytic model (RK4, step ``h``) over ``duration``.

    Drift is ``max_t |E(t) - E(0)|`` relative to the largest kinetic energy of the run (the
    potential energy's zero is arbitrary, so ``E(0)`` is no scale).
    """
    with float64():
        v = nominal_params().vehicle
        q, qd = (jnp.asarray(a[0]) for a in random_states(1, seed))
        u = jnp.zeros(6)

        def body(x, _):
            x = dyn.rk4_step(v, x[0], x[1], u, h)
            return x, (dyn.total_energy(v, *x), dyn.kinetic_energy(v, *x))

        _, (E, T) = jax.jit(lambda x: jax.lax.scan(body, x, None, length=int(round(duration / h))))((q, qd))
        E0 = float(dyn.total_energy(v, q, qd))
        drift = float(jnp.max(jnp.abs(E - E0)) / jnp.max(T))
    return _check("energy_drift_unforced", drift, 1e-6, f"RK4 h={h:g} s over {duration:g} s, relative to max kinetic energy")


def constant_input_trajectories(duration: float = 2.0, h: float = 2.5e-4, seed: int = 3):
    """Payload paths (n, 3) of the MJX rigid plant and the analytic model (RK4, step ``h``).

    Same random initial state; the same constant input ``u`` enters MuJoCo as raw rotor thrusts
    ``A^-1 [f_T, tau]`` and arm torques (no mixer saturation or lag). Must be called under x64.
    """
    params = nominal_params()
    v = params.vehicle
    plant = BuiltinPlant("rigid", params)
    q0, qd0 = (jnp.asarray(a[0]) for a in random_states(1, seed, rate_scale=0.2))
    u = jnp.array([1.01 * float(v.m_total) * v.g, 2e-4, -1e-4, 1e-4, 2e-4, -1e-4])
    ctrl = jnp.concatenate([jnp.linalg.solve(actuators.allocation_matrix(params.actuator), u[:4]), u[4:]])
    n_steps = int(round(duration / params.actuator.dt))
    sub = int(round(params.actuator.dt / h))

    def mj_body(s, _):
        s = plant.step_wrench(params, s, ctrl)
        return s, payload_position("rigid", v, s.data.qpos)

    def an_body(x, _):
        x, _ = jax.lax.scan(lambda y, _: (dyn.rk4_step(v, y[0], y[1], u, h), None), x, None, length=sub)
        return x, kin.forward_kinematics(v, x[0]).p_world_payload

    _, p_mj = jax.jit(lambda s: jax.lax.scan(mj_body, s, None, length=n_steps))(plant.init(params, q0, qd0))
    _, p_an = jax.jit(lambda x: jax.lax.scan(an_body, x, None, length=n_steps))((q0, qd0))
    return np.asarray(p_mj), np.asarray(p_an)


def check_trajectory(duration: float = 2.0) -> Check:
    """Rigid MJX plant and analytic model keep the payload within 1 mm of each other."""
    with float64():
        p_mj, p_an = constant_input_trajectories(duration)
    err = np.max(np.linalg.norm(p_mj - p_an, axis=1))
    return _check("trajectory_vs_mujoco_m", err, 1e-3, f"max payload distance over {duration:g} s, constant input")


def _rollout(plant: Plant, params, state, u, n_steps):
    v = params.vehicle

    def body(s, _):
        s = plant.step(params, s, u)
        return s, (s.data.qpos[0:3], cable_length(plant.kind, v, s.data.qpos), s.data.qfrc_constraint)

    return jax.jit(lambda s: jax.lax.scan(body, s, None, length=n_steps))(state)


def check_tendon_at_rest(duration: float = 2.0) -> list[Check]:
    """Tendon plant hanging from a hovering vehicle: tension equals m_p g, stretch < 0.1 % of l_p."""
    params = nominal_params()
    v = params.vehicle
    plant = BuiltinPlant("tendon", params)
    u = jnp.array([float(v.m_total) * v.g, 0, 0, 0, 0, 0], jnp.float32)
    n = int(round(duration / params.actuator.dt))
    _, (_, length, qfrc) = _rollout(plant, params, plant.init(params, hover_state(p0=(0, 0, 3))), u, n)
    tension = np.linalg.norm(np.asarray(qfrc)[n // 2:, 8:11], axis=1)  # payload translational dofs
    weight = float(v.mp) * v.g
    stretch = float(np.max(np.asarray(length)) - float(v.lp)) / float(v.lp)
    return [
        _check("tendon_tension_rel_error", np.max(np.abs(tension - weight)) / weight, 0.01,
               f"|T - m_p g| / m_p g over the last {duration / 2:g} s, m_p g = {weight:.4f} N"),
        _check("tendon_stretch_rel", max(stretch, 0.0), 1e-3, "max (length - l_p) / l_p at rest"),
    ]


def check_tendon_slack(duration: float = 0.15, lift: float = 0.3) -> list[Check]:
    """A payload lifted ``lift`` m towards the hook falls freely: no cable force, ballistic path."""
    params = nominal_params()
    v = params.vehicle
    plant = BuiltinPlant("tendon", params)
    s0 = plant.init(params, hover_state(p0=(0, 0, 3)))
    qpos = s0.data.qpos.at[11].add(lift)
    s0 = s0._replace(data=s0.data.replace(qpos=qpos))
    u = jnp.array([float(v.m_total) * v.g, 0, 0, 0, 0, 0], jnp.float32)
    n = int(round(duration / params.actuator.dt))
    s1, (_, length, qfrc) = _rollout(plant, params, s0, u, n)
    slack = np.asarray(length) < float(v.lp)
    force = np.linalg.norm(np.asarray(qfrc)[:, 8:11], axis=1)
    # semi-implicit Euler integrates a constant acceleration exactly in velocity
    vz_free = float(s0.data.qvel[10]) - v.g * duration
    fall_err = abs(float(s1.data.qvel[10]) - vz_free)
    return [
        _check("slack_cable_force_N", np.max(force[slack]) if slack.all() else np.inf, 1e-6,
               f"max cable force while slack (slack the whole {duration:g} s: {bool(slack.all())})"),
        _check("slack_free_fall_error_m_s", fall_err, 1e-3, f"payload vertical speed vs free fall after {duration:g} s"),
    ]


def check_hover(duration: float = 5.0) -> Check:
    """Hover rotor speeds keep the rigid plant within 1 mm of its start for ``duration``."""
    params = nominal_params()
    v = params.vehicle
    plant = BuiltinPlant("rigid", params)
    p0 = np.array([0.0, 0.0, 3.0])
    u = jnp.array([float(v.m_total) * v.g, 0, 0, 0, 0, 0], jnp.float32)
    n = int(round(duration / params.actuator.dt))
    _, (pos, _, _) = _rollout(plant, params, plant.init(params, hover_state(p0=p0)), u, n)
    dev = np.max(np.linalg.norm(np.asarray(pos) - p0, axis=1))
    return _check("hover_deviation_m", dev, 1e-3, f"max UAV displacement over {duration:g} s, float32")


def check_thrust_clipping() -> list[Check]:
    """Commands outside the bounds are clipped as SPEC section 2 says (float32)."""
    params = nominal_params()
    v, act = params.vehicle, params.actuator
    f_lo, f_hi = (float(x) for x in thrust_bounds(v, act))
    mix = jax.jit(lambda u: actuators.mix(v, act, u))
    high = mix(jnp.array([100.0, 0, 0, 0, 0.5, -0.5]))
    low = mix(jnp.array([0.0, 0, 0, 0, 0, 0]))
    # a huge roll torque at hover thrust: total thrust kept, roll scaled, rotors within bounds
    roll = mix(jnp.array([float(v.m_total) * v.g, 50.0, 0, 1.0, 0, 0]))
    omega = np.asarray(roll.omega_cmd)
    expected_hi = min(act.thrust_max_ratio * float(v.m_total) * v.g, act.thrust_cap, 4 * act.kf * act.omega_max**2)
    expected_lo = max(act.thrust_min_ratio * float(v.m_total) * v.g, 4 * act.kf * act.omega_min**2)
    err = max(abs(float(high.wrench[0]) - expected_hi), abs(float(low.wrench[0]) - expected_lo),
              abs(f_hi - expected_hi), abs(f_lo - expected_lo))
    thrust_kept = abs(float(roll.wrench[0]) - float(v.m_total) * v.g)
    in_bounds = bool(np.all(omega >= act.omega_min - 1e-3) and np.all(omega <= act.omega_max + 1e-3))
    torque_err = float(np.max(np.abs(np.asarray(high.tau_joint_cmd)) - act.tau_joint_max))
    return [
        _check("thrust_clip_error_N", err, 1e-3, f"total thrust clipped to [{expected_lo:.2f}, {expected_hi:.2f}] N"),
        _check("thrust_priority_error_N", thrust_kept if in_bounds and abs(float(roll.wrench[3])) < 1e-6 else np.inf, 1e-3,
               "saturated roll: total thrust kept, yaw dropped, rotor speeds in bounds"),
        _check("joint_torque_clip_N_m", max(torque_err, 0.0), 1e-6, f"|tau_joint| <= {act.tau_joint_max} N m"),
    ]


def batched_and_looped(n_steps: int = 300, kind: str = "tendon"):
    """Final plant states (qpos) of 8 plants with different (m_p, l_p): vmapped and one by one."""
    mps = np.array([0.10, 0.24, 0.50, 0.10, 0.24, 0.50, 0.30, 0.15])
    lps = np.array([0.50, 1.15, 2.00, 2.00, 0.50, 1.15, 0.80, 1.60])
    base = nominal_params()
    plant = BuiltinPlant(kind, base)

    def params_of(mp, lp):
        return base._replace(vehicle=base.vehicle._replace(mp=mp, lp=lp))

    def run(mp, lp):
        p = params_of(mp, lp)
        q0 = hover_state(p0=(0, 0, 3)).at[8].set(0.2).at[9].set(-0.1)
        u = jnp.array([float(base.vehicle.m_total) * 9.81, 1e-3, -1e-3, 0.0, 0.01, -0.01], jnp.float32)
        s, _ = jax.lax.scan(lambda s, _: (plant.step(p, s, u), None), plant.init(p, q0), None, length=n_steps)
        return s.data.qpos

    run_jit = jax.jit(run)
    batched = np.asarray(jax.jit(jax.vmap(run))(jnp.asarray(mps, jnp.float32), jnp.asarray(lps, jnp.float32)))
    looped = np.stack([np.asarray(run_jit(jnp.float32(a), jnp.float32(b))) for a, b in zip(mps, lps)])
    return batched, looped


def check_batched_vs_looped() -> Check:
    batched, looped = batched_and_looped()
    diff = float(np.max(np.abs(batched - looped)))
    return _check("batched_vs_looped_qpos", diff, 1e-5, "8 tendon plants, (m_p, l_p) batched vs one by one, 0.3 s")


MODEL_PLANT_BOUND_M = {"float64": 1e-7, "float32": 2e-4}  # ~30x / ~17x the largest differences measured


def check_model_plant(dtype_name: str = "float64", model_params=None) -> Check:
    """The model plant against the rigid MJX plant, closed loop, every scenario, pd and mcg/coop, 10 s
    (``plant_agreement``): the largest payload distance. Measured on a 2-core Intel Xeon: 3.5e-9 m in
    float64, 1.2e-5 m in float32 (the float32 figure is rounding that the closed loop carries)."""
    with float64(dtype_name == "float64"):
        a = plant_agreement.agreement(jnp.dtype(dtype_name), 10.0, model_params)
    worst = max(a.per_case, key=a.per_case.get)
    return _check(f"model_plant_{dtype_name}_m", a.payload_m, MODEL_PLANT_BOUND_M[dtype_name],
                  f"model vs rigid MJX plant, max payload distance, 4 scenarios x (pd, mcg/coop), 10 s "
                  f"(worst {worst[0]} {worst[1]}; UAV {a.position_m:.2g} m, angles {a.angles_rad:.2g} rad)")


CHECKS: dict[str, Callable[[], Check | list[Check]]] = {
    "mass_gravity": check_mass_and_gravity,
    "skew": check_skew_symmetry,
    "energy": check_energy,
    "trajectory": check_trajectory,
    "tendon_rest": check_tendon_at_rest,
    "tendon_slack": check_tendon_slack,
    "hover": check_hover,
    "thrust_clip": check_thrust_clipping,
    "batched": check_batched_vs_looped,
    "model_plant": check_model_plant,
    "model_plant_f32": lambda: check_model_plant("float32"),
}


def run_checks(names: list[str] | None = None, progress: Callable[[str], None] | None = None) -> list[Check]:
    """Run the named checks (all by default) and return their flattened results."""
    out: list[Check] = []
    for name in names or list(CHECKS):
        if progress:
            progress(name)
        res = CHECKS[name]()
        out.extend(res if isinstance(res, list) else [res])
    return out


def validate(names: list[str] | None = None, progress: Callable[[str], None] | None = None) -> list[Check]:
    """Python API of ``quadarm validate``: run the model checks and return them.

    Args:
      names: subset of ``CHECKS`` keys; all checks when ``None``.
      progress: called with each check's name before it runs.
    Raises:
      ValueError: on an unknown check name.
    """
    unknown = sorted(set(names or []) - set(CHECKS))
    if unknown:
        raise ValueError(f"--only: unknown check {unknown[0]!r}; choose from {', '.join(CHECKS)}")
    return run_checks(names, progress)


def format_table(checks: list[Check]) -> str:
    """Plain-text table: check, figure, bound, pass/fail, and what the figure is."""
    rows = [("check", "figure", "bound", "result", "what")]
    rows += [(c.name, f"{c.figure:.3e}", f"{c.bound:.1e}", "pass" if c.passed else "FAIL", c.detail) for c in checks]
    widths = [max(len(r[i]) for r in rows) for i in range(4)]
    lines = ["  ".join(r[i].ljust(widths[i]) for i in range(4)) + "  " + r[4] for r in rows]
    lines.insert(1, "-" * len(lines[0]))
    return "\n".join(lines)
