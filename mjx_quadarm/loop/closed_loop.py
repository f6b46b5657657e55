"""The closed loop, written once: measure -> reference -> controller -> plant, for one vehicle.

Every sweep row, single run, tuning rollout and identification flight runs this loop. What
varies between rows is data (a ``Row``: control law, swing mode, estimator on/off, scenario and
its numbers, gains, active steps), so one traced program serves a whole sweep; only the plant
and whether the Monte-Carlo model has sensor noise or a gust (fixed within a sweep) are chosen
when a ``Loop`` is built, as crazyflow builds its step pipeline once.

One step is a chain of named stages (in the manner of MJX's ``forward.py``):

1. ``measure``: the true 10-DOF state from the plant; sensor noise on what the controller sees;
2. ``terms`` and ``estimate``: ``M, C q_dot, G`` of the controller's model once at the measured
   state (with the payload's slope, since they are affine in ``m_p``), shared by the law and the
   payload-mass RLS (section 4.4), which folds in the measurement; rows with the estimator on give
   the controller's model its estimate (certainty equivalence);
3. ``reference`` and ``feedforward``: the row's scenario (``scenarios.reference_at``), and the
   attitude feed-forward for laws that use it (``Law.feedforward``);
4. ``control``: the row's law (``laws.LAWS``, ``lax.switch`` on ``Row.law``);
5. ``observe``: the metrics accumulator (SPEC 7, always: it decides divergence);
6. ``actuate``: an optional input offset (excitation torques), the gust, ``Plant.step``;
   the state freezes after the row's active steps or its divergence.

``Loop.step`` returns the new carry and a ``View`` of the step; observers turn views into what a
caller keeps (``record_sample`` for time series, ``tune.objective`` its loss terms, ``sysid.flights`` its
regression records), so every caller flies exactly the loop the sweep evaluates.
"""

from __future__ import annotations

import math
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mjx_quadarm.control import estimation as est
from mjx_quadarm.control.attitude import desired_rotation, feedforward_rates
from mjx_quadarm.control.laws import AttitudeFF, ControlInfo, LAWS
from mjx_quadarm.loop import metrics, montecarlo as mcarlo, scenarios as traj
from mjx_quadarm.model import dynamics as dyn
from mjx_quadarm.model.params import PlantParams, VehicleParams
from mjx_quadarm.plant.actuators import applied_input
from mjx_quadarm.plant.interface import Plant


class Row(NamedTuple):
    """What one rollout flies, every field a batchable leaf (SPEC 5-6).

    law: int32 index of ``laws.LAWS``; mode: int32 index of ``laws.SWING_MODES``;
    rls: bool, the payload-mass estimator feeds the model; scenario: int32 index of
    ``scenarios.SCENARIOS``; sp: its ``ScenarioParams`` (speed [m/s], accel [m/s^2], corner radius [m]);
    gains: every registered law's gains (``laws.gains_by_law``); n_active: int32, steps that
    count (later steps freeze state and metrics, so rows of any length share one program).
    """

    law: jnp.ndarray  # (or a Python int: the structure is fixed when traced, one branch only)
    mode: jnp.ndarray
    rls: jnp.ndarray
    scenario: jnp.ndarray
    sp: traj.ScenarioParams
    gains: dict
    n_active: jnp.ndarray


class Extras(NamedTuple):
    """Per-rollout Monte-Carlo inputs beyond the physics, each a batchable leaf.

    noise_key, noise: sensor-noise key and standard deviations (``montecarlo.SensorNoise``);
    gust, gust_draw: the gust's shape and this rollout's start time and heading;
    rls: the payload-mass estimator's settings.
    """

    noise_key: jnp.ndarray
    noise: mcarlo.SensorNoise
    gust: mcarlo.Gust
    gust_draw: mcarlo.GustDraw
    rls: est.RLSParams = est.RLSParams()


def default_extras(dtype=jnp.float32) -> Extras:
    """No noise, no gust, the paper's RLS settings."""
    z = jnp.zeros((), dtype)
    return Extras(jax.random.PRNGKey(0), mcarlo.SensorNoise(*([z] * len(mcarlo.SensorNoise._fields))),
                  mcarlo.Gust(z, z + 1, z, z), mcarlo.GustDraw(z, z), est.cast(est.RLSParams(), dtype))


I_POS_MAX = 0.5  # [m s] anti-windup: each axis of the position-error integral is clamped to this


class Carry(NamedTuple):
    """The loop's state between steps: the plant's compact state (what its next step reads,
    ``mjx_plant.CompactState``: 0.2 kB where the whole ``mjx.Data`` is several), the estimator, the metrics,
    and the integral of the measured position error ``int (p_d - p) dt`` [m s] for the laws' integral
    action (``ki_pos``), clamped per axis to ``I_POS_MAX`` (anti-windup by clamping)."""

    plant: Any  # the plant's compact state (Plant.compact)
    estimator: est.RLSState
    metrics: metrics.MetricsCarry
    p_err_int: jnp.ndarray


class View(NamedTuple):
    """One step as observers see it (world frame, SI units), before the plant advances."""

    k: jnp.ndarray
    t: jnp.ndarray
    q: jnp.ndarray  # true 10-DOF state
    qd: jnp.ndarray
    ref: traj.Reference
    u: jnp.ndarray  # controller command (before any input offset)
    info: ControlInfo
    cable_length: jnp.ndarray
    state: Any  # plant state at the step's start
    new_state: Any  # after the step (frozen rows: its rotor and joint lags unchanged)
    mp_model: jnp.ndarray  # the payload mass in the controller's model [kg]


def _concrete(x) -> bool:
    """Whether a ``Row`` field is a Python or NumPy scalar (a structure fixed when traced) rather
    than batch data: single runs, the tuner and sysid flights trace only their own branch."""
    return isinstance(x, (bool, int, np.bool_, np.integer))


def n_steps_for(horizon_s: float, dt: float) -> int:
    return int(math.ceil(round(horizon_s / dt, 6)))


def initial_q(dtype=jnp.float32):
    """Every scenario starts hovering at ``[0, 0.5, 0.98]`` with arm and cable vertical."""
    return jnp.zeros(10, dtype).at[0:3].set(jnp.asarray(traj.P_INITIAL, dtype))


def attitude_feedforward(reference: Callable, model: VehicleParams, t) -> AttitudeFF:
    """Desired body rate and its derivative of the attitude the reference acceleration demands."""
    g_vec = model.g * jnp.array([0.0, 0.0, 1.0], jnp.asarray(t).dtype)

    def R_d_of_t(tt):
        r = reference(tt)
        return desired_rotation(r.a + g_vec, r.yaw)

    return AttitudeFF(*feedforward_rates(R_d_of_t, t))


class Loop:
    """The closed loop of one vehicle on ``plant`` (see the module docstring).

    noise, gusts: compile in sensor noise and the gust of ``Extras``. reference: replaces the
    row's scenario by ``reference(t) -> Reference`` (excitation flights); input_offset:
    ``t -> (6,)`` added to the command before the mixer (excitation torques).
    """

    def __init__(self, plant: Plant, noise: bool = False, gusts: bool = False,
                 reference: Callable | None = None, input_offset: Callable | None = None):
        self.plant, self.noise, self.gusts = plant, bool(noise), bool(gusts)
        self.reference_override, self.input_offset = reference, input_offset

    # ------------------------------------------------------------------ stages
    def reference(self, row: Row, t):
        if self.reference_override is not None:
            return self.reference_override(t)
        return traj.reference_at(row.scenario, row.sp, t)

    def feedforward(self, row: Row, model: VehicleParams, t) -> AttitudeFF:
        """Evaluated for every row and zeroed where the row's law takes none (a batched ``lax.cond``
        measured 5x slower than this on the CPU: 5.1 against 1.0 ms a step at batch 128)."""
        zero = AttitudeFF(jnp.zeros(3, t.dtype), jnp.zeros(3, t.dtype))
        if self.reference_override is not None or not any(law.feedforward for law in LAWS.entries()):
            return zero
        if _concrete(row.law):  # one structure, known when traced: only what this law needs
            if not LAWS.entries()[int(row.law)].feedforward:
                return zero
            return attitude_feedforward(lambda tt: self.reference(row, tt), model, t)
        needs = jnp.asarray([law.feedforward for law in LAWS.entries()])[row.law]
        ff = attitude_feedforward(lambda tt: self.reference(row, tt), model, t)
        return AttitudeFF(jnp.where(needs, ff.w_d, 0.0), jnp.where(needs, ff.w_d_dot, 0.0))

    @staticmethod
    def needs_terms(row: Row) -> bool:
        """Whether the row's law (any law, for a batch of rows) takes the shared model terms."""
        if _concrete(row.law):
            return LAWS.entries()[int(row.law)].model_terms
        return any(law.model_terms for law in LAWS.entries())

    @staticmethod
    def control(row: Row, model: VehicleParams, act, ref, ff, q, qd, terms: dyn.Terms | None = None):
        def call(law, gains, *ops):
            if law.model_terms and terms is not None:
                return law.control(gains, *ops, terms=terms)
            return law.control(gains, *ops)

        if _concrete(row.law):
            law = LAWS.entries()[int(row.law)]
            return call(law, row.gains[law.name], model, act, ref, ff, q, qd, row.mode)
        branches = [lambda ops, law=law: call(law, ops[0][law.name], *ops[1:]) for law in LAWS.entries()]
        return jax.lax.switch(row.law, branches, (row.gains, model, act, ref, ff, q, qd, row.mode))

    # ------------------------------------------------------------------ init and step
    def init(self, pp: PlantParams, row: Row, extras: Extras, dtype=None) -> Carry:
        dtype = jnp.zeros(()).dtype if dtype is None else dtype
        state = self.plant.init(pp, initial_q(dtype))
        q0, qd0 = self.plant.measure(pp, state)
        return Carry(self.plant.compact(state), est.init(extras.rls, q0, qd0), metrics.init(dtype), jnp.zeros(3, dtype))

    def step(self, pp: PlantParams, model: VehicleParams, row: Row, extras: Extras, carry: Carry, k):
        """One control and physics period ``k -> k + 1``: ``(carry, View)``. Each stage runs in a
        ``jax.named_scope`` of its name, so the optimized HLO (and a profile) shows what each costs."""
        plant, act = self.plant, pp.actuator
        compact, e, mc, e_int = carry
        state = plant.expand(pp, compact)
        dtype = state.omega_rotor.dtype
        t = k.astype(dtype) * act.dt
        active = k < row.n_active
        with jax.named_scope("measure"):
            q, qd = plant.measure(pp, state)
            q_meas, qd_meas = q, qd
            if self.noise:
                n = mcarlo.noise_vector(extras.noise_key, k, extras.noise, dtype)
                q_meas, qd_meas = q + n[:10], qd + n[10:]
        # model terms: one evaluation at the measured state, shared by the estimator and the law
        estimating = not (_concrete(row.rls) and not bool(row.rls))
        terms = None
        with jax.named_scope("terms"):
            if estimating:
                terms, slope = dyn.model_and_payload_terms(model, q_meas, qd_meas)
            elif self.needs_terms(row):
                terms = dyn.model_terms(model, q_meas, qd_meas)
        # estimate (skipped when the row is known, when traced, to fly without the estimator)
        ctrl_model = model
        if estimating:
            with jax.named_scope("estimate"):
                e = est.update(extras.rls, e, terms, slope, model.mp, q_meas, qd_meas, act.dt)
                mp_ctrl = jnp.where(row.rls, e.m_hat, model.mp)
                ctrl_model = model._replace(mp=mp_ctrl)
                terms = dyn.shift_mass(terms, slope, mp_ctrl - model.mp)  # exactly unchanged where rls is off
        # reference, feed-forward, control
        with jax.named_scope("reference"):
            ref = self.reference(row, t)._replace(e_int=e_int)
        with jax.named_scope("feedforward"):
            ff = self.feedforward(row, ctrl_model, t)
        with jax.named_scope("control"):
            u, info = self.control(row, ctrl_model, act, ref, ff, q_meas, qd_meas, terms)
        with jax.named_scope("observe"):
            length = plant.cable_length(pp, state)
            window = traj.window_at(row.scenario, row.sp, dtype)
            mc_new = metrics.update(traj.settle_kind(row.scenario), mc, t, window, q, qd, ref.p, length,
                                    pp.vehicle.lp, traj.entry_at(row.scenario, row.sp, dtype), state.tau_joint)
            if estimating:
                v_true = pp.vehicle
                mp_eff = v_true.m_total - (model.m0 + model.m1 + model.m2)
                mc_est = metrics.update_estimate(mc_new, t, e.m_hat, v_true.mp, mp_eff)
                mc_new = jax.tree_util.tree_map(lambda a, b: jnp.where(row.rls, a, b), mc_est, mc_new)
            mc = jax.tree_util.tree_map(lambda a, b: jnp.where(active, a, b), mc_new, mc)
        with jax.named_scope("actuate"):
            u_plant = u if self.input_offset is None else u + self.input_offset(t)
            f_ext = mcarlo.gust_force(extras.gust, extras.gust_draw, t) if self.gusts else None
            stepped = plant.step(pp, state, u_plant, f_ext)
            freeze = mc.diverged | ~active
            # one select of the compact state (what the next step reads) freezes a finished row
            new_compact = jax.tree_util.tree_map(lambda a, b: jnp.where(freeze, a, b).astype(a.dtype), compact,
                                                 plant.compact(stepped))
            new_state = stepped._replace(omega_rotor=new_compact.omega_rotor, tau_joint=new_compact.tau_joint)
            if estimating:
                e = est.applied(e, applied_input(act, stepped.omega_rotor, stepped.tau_joint))
            e_int_new = jnp.clip(e_int + (ref.p - q_meas[0:3]) * act.dt, -I_POS_MAX, I_POS_MAX)
            e_int = jnp.where(freeze, e_int, e_int_new)
        view = View(k, t, q, qd, ref, u, info, length, state, new_state, ctrl_model.mp)
        return Carry(new_compact, e, mc, e_int), view

    # ------------------------------------------------------------------ whole rollouts
    def run(self, pp: PlantParams, model: VehicleParams, row: Row, extras: Extras | None, n_steps: int,
            observe: Callable | None = None, every: int = 1, k0: int = 0, carry: Carry | None = None,
            unroll: int = 1):
        """``n_steps`` steps from ``carry`` (default: the start) at step ``k0``: ``(carry, outputs)``.

        ``observe(view) -> pytree`` is kept every ``every`` steps (stacked along axis 0), or
        nothing when ``observe`` is None.
        """
        extras = default_extras() if extras is None else extras
        carry = self.init(pp, row, extras) if carry is None else carry
        if observe is None:
            carry, _ = jax.lax.scan(lambda c, k: (self.step(pp, model, row, extras, c, k)[0], None), carry,
                                    k0 + jnp.arange(n_steps), unroll=unroll)
            return carry, None
        if n_steps % every:
            raise ValueError(f"every={every} must divide n_steps={n_steps}")

        def step(c, k):
            c, view = self.step(pp, model, row, extras, c, k)
            return c, observe(view)

        def chunk(c, kk):
            c, out = jax.lax.scan(step, c, kk + jnp.arange(every))
            return c, jax.tree_util.tree_map(lambda x: x[0], out)

        if every == 1:
            return jax.lax.scan(step, carry, k0 + jnp.arange(n_steps), unroll=unroll)
        return jax.lax.scan(chunk, carry, k0 + every * jnp.arange(n_steps // every))


class Sample(NamedTuple):
    """One recorded time-series sample (world frame, SI units)."""

    t: jnp.ndarray
    q: jnp.ndarray  # true 10-DOF state
    qd: jnp.ndarray
    p_ref: jnp.ndarray
    p_payload: jnp.ndarray
    u: jnp.ndarray  # controller command
    tau_joint: jnp.ndarray  # applied (lagged) arm torques
    omega_rotor: jnp.ndarray
    cable_length: jnp.ndarray
    shaping: jnp.ndarray
    mp_hat: jnp.ndarray  # the controller model's payload mass [kg] (the estimate with the RLS)


def sample_observer(plant: Plant, pp: PlantParams):
    """The time-series observer of single runs: ``View -> Sample``."""

    def observe(v: View) -> Sample:
        return Sample(v.t, v.q, v.qd, v.ref.p, plant.payload_position(pp, v.state), v.u,
                      v.state.tau_joint, v.state.omega_rotor, v.cable_length, v.info.shaping, v.mp_model)

    return observe
