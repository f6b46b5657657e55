"""Reference trajectories of the paper's experiments (Section 6; SPEC section 6).

A scenario is chosen when the rollout is built (``Scenario``, a ``(str, Enum)``); its numbers
(speed, acceleration) are pytree leaves of ``ScenarioParams`` so one compiled rollout serves a
whole batch of speeds. ``reference(scenario, sp, t)`` gives the desired UAV position, velocity
and acceleration (world frame) and yaw at time ``t``; ``window`` the evaluation interval;
``horizon`` the duration to simulate.

Every scenario but ``step`` starts with a 3-s cubic transition from ``[0, 0.5, 0.98]`` to its
start point and a 1-s hover, so the scenario proper starts at ``T_PREFIX = 4 s``. ``step`` is
its own prefix: the same 3-s transition to ``[0, 0.5, 2]``, hover, and at 5 s a 5-s cubic
maneuver to ``[1, 1.5, 3]`` (Remark 7: "within 5 s"; zero velocity at both ends). The figure-8
ramps its path speed from 0 to v over ``FIG8_RAMP = 2 s`` (a quintic in time: acceleration and
jerk continuous), and its evaluation window is the full loop after the ramp; the ramp itself is
the scenario's ``entry`` interval (``entry_max_swing_deg``, ``entry_max_error_m``). The square
starts at full speed at 4 s (velocity reference jumps, position is continuous), as the paper's
does.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mjx_quadarm.control.reference import Reference
from mjx_quadarm.core.registry import Registry
from mjx_quadarm.model.params import G_WORLD

T_TRANSITION = 3.0
T_PREFIX = 4.0
P_INITIAL = (0.0, 0.5, 0.98)

STEP_FROM = (0.0, 0.5, 2.0)
STEP_TO = (1.0, 1.5, 3.0)
STEP_TIME = 5.0
STEP_DURATION = 5.0  # the maneuver's cubic [s] (Remark 7)
STEP_WINDOW = 20.0

FIG8_RAMP = 2.0  # path-speed ramp from hover to v [s] (SPEC 6)

FIG8_START = (0.0, 0.0, 3.0)
SQUARE_SIDE, SQUARE_RADIUS, SQUARE_Z = 3.0, 0.5, 3.0
SQUARE_LOOP_TIME = 30.0
ACCEL_START = (0.0, 0.0, 3.0)
ACCEL_CRUISE = 2.0
ACCEL_WINDOW = 60.0


class Scenario(str, Enum):
    STEP = "step"
    FIGURE8 = "figure8"
    SQUARE = "square"
    ACCEL_BRAKE = "accel_brake"


class ScenarioParams(NamedTuple):
    """Numbers of a scenario.

    Attributes:
      speed: path speed [m/s] (figure8, square), or cruise speed (accel_brake); unused by step.
      accel: acceleration and braking magnitude [m/s^2] (accel_brake only).
      corner_radius: radius of the square's rounded corners [m] (square only; the paper's 0.5 m).
        At 0 the corners are sharp: the path speed stays the same, so at each corner the velocity
        reference turns by 90 degrees at once (a step of sqrt(2) v) and the acceleration reference
        has no impulse; the controller sees the step through its velocity error.
    """

    speed: float
    accel: float
    corner_radius: float = 0.5


def default_accel(speed) -> float:
    """accel_brake acceleration: 0.3 g up to 3 m/s, 0.5 g from 5 m/s, linear between (SPEC section 6)."""
    frac = np.clip((np.asarray(speed, dtype=float) - 3.0) / 2.0, 0.0, 1.0)
    return float((0.3 + 0.2 * frac) * G_WORLD)


def square_perimeter(corner_radius=SQUARE_RADIUS):
    """Length of one square loop [m] with corners of ``corner_radius`` [m]."""
    return 4 * (SQUARE_SIDE - 2 * corner_radius) + 2 * np.pi * corner_radius


def default_speed(scenario: Scenario | str) -> float:
    """Speed used when a run gives none: 1.5 m/s (figure8), one loop in 30 s (square), 3 m/s (accel_brake)."""
    return SCENARIOS.get(scenario).default_speed


def make_params(scenario: Scenario | str, speed: float | None = None, accel: float | None = None,
                corner_radius: float | None = None) -> ScenarioParams:
    speed = default_speed(scenario) if speed is None else float(speed)
    accel = default_accel(speed) if accel is None else float(accel)
    corner_radius = SQUARE_RADIUS if corner_radius is None else float(corner_radius)
    return ScenarioParams(speed=speed, accel=accel, corner_radius=corner_radius)


# ---------------------------------------------------------------------------- figure-8 geometry
def _fig8(th):
    return jnp.stack([2.0 * jnp.sin(2 * th), 4.0 * jnp.sin(th), 3.0 + 0.3 * jnp.sin(th)])


def _fig8_arclength_table(n: int = 4096):
    """Arc length ``s(theta)`` over one period (theta in [0, 2 pi]), by Simpson's rule (NumPy, once)."""
    th = np.linspace(0.0, 2 * np.pi, 16 * n + 1)
    dp = np.stack([4.0 * np.cos(2 * th), 4.0 * np.cos(th), 0.3 * np.cos(th)])
    speed = np.linalg.norm(dp, axis=0)
    seg = (th[2::2] - th[:-2:2]) / 6 * (speed[:-2:2] + 4 * speed[1::2] + speed[2::2])
    s = np.concatenate([[0.0], np.cumsum(seg)])
    return th[::2], s


_FIG8_TH, _FIG8_S = _fig8_arclength_table()
FIG8_LENGTH = float(_FIG8_S[-1])


_BUCKETS: dict = {}


def _fig8_buckets(dtype):
    """``(S, w, first)`` for an O(1) search of the arc-length table in ``dtype``: ``S`` the table
    padded with two ``+inf``, bucket width ``w`` half its smallest step (so a bucket holds at most
    one breakpoint), ``first[j]`` the last index with ``S <= j w`` (NumPy, once per dtype)."""
    key = np.dtype(dtype).name
    if key not in _BUCKETS:
        S = _FIG8_S.astype(dtype)
        w = float(np.diff(S.astype(np.float64)).min()) * 0.5
        j = np.arange(int(np.ceil(float(S[-1]) / w)) + 2)
        first = np.searchsorted(S.astype(np.float64), j * w, side="right") - 1
        _BUCKETS[key] = (np.concatenate([S, np.full(2, np.inf, dtype)]), np.asarray(w, dtype),
                         np.maximum(first, 0).astype(np.int32))
    return _BUCKETS[key]


def _interp_fig8(s):
    """``jnp.interp(s, S, TH)`` on the arc-length table, bit for bit (tested), in O(1): the bucket of
    ``s`` gives the breakpoint to within one either way, so two comparisons replace the binary
    search (a 12-iteration loop, sequential kernels on a GPU)."""
    S_pad, w, first = _fig8_buckets(s.dtype)
    xp = jnp.asarray(S_pad[:-2])
    fp = jnp.asarray(_FIG8_TH, dtype=s.dtype)
    j = jnp.clip(jnp.floor(s / w).astype(jnp.int32), 0, first.shape[0] - 1)
    base = jnp.maximum(jnp.asarray(first)[j] - 1, 0)
    S_arr = jnp.asarray(S_pad)
    below = base + (S_arr[base + 1] <= s).astype(jnp.int32) + (S_arr[base + 2] <= s).astype(jnp.int32)
    i = jnp.clip(below + 1, 1, xp.shape[0] - 1)  # searchsorted(xp, s, side="right"), clipped as interp does
    df = fp[i] - fp[i - 1]
    dx = xp[i] - xp[i - 1]
    delta = s - xp[i - 1]
    dx0 = jnp.abs(dx) <= np.spacing(np.finfo(s.dtype).eps)
    f = jnp.where(dx0, fp[i - 1], fp[i - 1] + (delta / jnp.where(dx0, 1, dx)) * df)
    f = jnp.where(s < xp[0], fp[0], f)
    return jnp.where(s > xp[-1], fp[-1], f)


@jax.custom_jvp
def _fig8_theta(s):
    """Curve parameter at arc length ``s`` in [0, L]: table look-up, with the exact derivative
    ``d theta / d s = 1 / |p'(theta)|`` (so nested jvps give exact jerk and snap)."""
    return _interp_fig8(s)


@_fig8_theta.defjvp
def _fig8_theta_jvp(primals, tangents):
    th = _fig8_theta(primals[0])
    return th, tangents[0] / jnp.linalg.norm(jax.jacfwd(_fig8)(th))


def _fig8_at_arclength(s):
    """Position on the figure-8 at arc length ``s`` (periodic), with its derivatives d/ds."""
    s = jnp.mod(s, FIG8_LENGTH)
    th = _fig8_theta(s)
    d1 = jax.jacfwd(_fig8)(th)
    d2 = jax.jacfwd(jax.jacfwd(_fig8))(th)
    n1 = jnp.linalg.norm(d1)
    th_s = 1.0 / n1  # d theta / d s
    th_ss = -jnp.dot(d1, d2) / n1**4
    return _fig8(th), d1 * th_s, d2 * th_s**2 + d1 * th_ss


# ---------------------------------------------------------------------------- square geometry
def _square_at_arclength(s, corner_radius=SQUARE_RADIUS):
    """Rounded square in the plane z = 3 starting at (0, 0) heading +x, counter-clockwise."""
    a = SQUARE_SIDE
    r = jnp.asarray(corner_radius, s.dtype)
    r_div = jnp.maximum(r, 1e-9)  # sharp corners (r = 0): no arc is ever reached, see ScenarioParams
    straight = a - 2 * r
    arc = 0.5 * np.pi * r
    side = straight + arc
    s = jnp.mod(s, 4 * side)
    k = jnp.floor(s / side)
    u = s - k * side  # along the current side: first half-straight ... see below
    # one side (before rotation): straight from (-straight/2, 0) to (straight/2, 0), then a
    # quarter arc about (straight/2, r). Start the loop at the middle of side 0.
    u = u + 0.5 * straight
    wrap = u >= side
    k = jnp.where(wrap, k + 1, k)
    u = jnp.where(wrap, u - side, u)
    on_arc = u > straight
    phi = (u - straight) / r_div
    x0 = u - 0.5 * straight
    p_loc = jnp.where(on_arc, jnp.stack([0.5 * straight + r * jnp.sin(phi), r - r * jnp.cos(phi)]),
                      jnp.stack([x0, jnp.zeros_like(x0)]))
    t_loc = jnp.where(on_arc, jnp.stack([jnp.cos(phi), jnp.sin(phi)]), jnp.stack([jnp.ones_like(x0), jnp.zeros_like(x0)]))
    n_loc = jnp.where(on_arc, jnp.stack([-jnp.sin(phi), jnp.cos(phi)]) / r_div,
                      jnp.zeros(2, dtype=s.dtype))
    # side k is side 0 rotated by k * 90 deg about the square's centre (0, a/2)
    ang = 0.5 * np.pi * k
    c, sn = jnp.cos(ang), jnp.sin(ang)
    rot = jnp.stack([jnp.stack([c, -sn]), jnp.stack([sn, c])])
    centre = jnp.array([0.0, 0.5 * a], dtype=s.dtype)
    p = centre + rot @ (p_loc - jnp.array([0.0, 0.5 * a], dtype=s.dtype))
    z = jnp.zeros((), dtype=s.dtype)
    return (jnp.concatenate([p, jnp.stack([z + SQUARE_Z])]), jnp.concatenate([rot @ t_loc, z[None]]),
            jnp.concatenate([rot @ n_loc, z[None]]))


# ---------------------------------------------------------------------------- helpers
def _cubic(p_a, p_b, t, duration):
    """Cubic blend ``p_a -> p_b`` with zero end velocities over ``duration``; held after."""
    tau = jnp.clip(t / duration, 0.0, 1.0)
    inside = (t >= 0) & (t <= duration)
    d = p_b - p_a
    p = p_a + d * (3 * tau**2 - 2 * tau**3)
    v = jnp.where(inside, d * (6 * tau - 6 * tau**2) / duration, 0.0)
    a = jnp.where(inside, d * (6 - 12 * tau) / duration**2, 0.0)
    return p, v, a


def _const(x, dtype):
    return jnp.asarray(np.asarray(x, dtype=float), dtype=dtype)


def start_point(scenario: Scenario | str):
    return SCENARIOS.get(scenario).start


def accel_times(sp: ScenarioParams):
    """(end of acceleration, start of braking, end of braking) [s] of accel_brake."""
    t_acc = sp.speed / sp.accel
    return T_PREFIX + t_acc, T_PREFIX + t_acc + ACCEL_CRUISE, T_PREFIX + 2 * t_acc + ACCEL_CRUISE


def _prefix(p_start, t):
    """The 3-s cubic from ``P_INITIAL`` to the scenario's start point, then hover."""
    dt = t.dtype
    return _cubic(_const(P_INITIAL, dt), _const(p_start, dt), t, T_TRANSITION)


def _after_prefix(p_start, t, p1, v1, a1):
    p0, v0, a0 = _prefix(p_start, t)
    after = t - T_PREFIX >= 0
    return Reference(jnp.where(after, p1, p0), jnp.where(after, v1, v0), jnp.where(after, a1, a0),
                     jnp.zeros((), t.dtype))


def _reference_step(sp: ScenarioParams, t) -> Reference:
    p0, v0, a0 = _prefix(STEP_FROM, t)
    p1, v1, a1 = _cubic(_const(STEP_FROM, t.dtype), _const(STEP_TO, t.dtype), t - STEP_TIME, STEP_DURATION)
    after = t >= STEP_TIME
    return Reference(jnp.where(after, p1, p0), jnp.where(after, v1, v0), jnp.where(after, a1, a0),
                     jnp.zeros((), t.dtype))


def speed_ramp(v, tau, duration):
    """Path length, speed and its rate ``(s, s_dot, s_ddot)`` at ``tau`` [s] after the start of a
    ramp from 0 to ``v`` over ``duration``: ``s_dot = v (10 x^3 - 15 x^4 + 6 x^5)``, ``x = tau /
    duration`` (zero acceleration and jerk at both ends), then ``v``."""
    x = jnp.clip(tau / duration, 0.0, 1.0)
    ramping = tau < duration
    s_ramp = v * duration * (2.5 * x**4 - 3.0 * x**5 + x**6)
    s = jnp.where(ramping, s_ramp, v * (jnp.maximum(tau, 0.0) - 0.5 * duration))
    s_dot = jnp.where(ramping, v * (10 * x**3 - 15 * x**4 + 6 * x**5), v)
    s_ddot = jnp.where(ramping, v / duration * (30 * x**2 - 60 * x**3 + 30 * x**4), 0.0 * v)
    return s, s_dot, s_ddot


def _reference_figure8(sp: ScenarioParams, t) -> Reference:
    s, s_dot, s_ddot = speed_ramp(sp.speed, jnp.maximum(t - T_PREFIX, 0.0), FIG8_RAMP)
    pp, dp, ddp = _fig8_at_arclength(s)
    return _after_prefix(FIG8_START, t, pp, dp * s_dot, ddp * s_dot**2 + dp * s_ddot)


def _reference_square(sp: ScenarioParams, t) -> Reference:
    pp, dp, ddp = _square_at_arclength(sp.speed * jnp.maximum(t - T_PREFIX, 0.0), sp.corner_radius)
    return _after_prefix((0.0, 0.0, SQUARE_Z), t, pp, dp * sp.speed, ddp * sp.speed**2)


def _reference_accel_brake(sp: ScenarioParams, t) -> Reference:
    dt = t.dtype
    tau = t - T_PREFIX
    t1, t2, t3 = accel_times(sp)
    acc, v_max = sp.accel, sp.speed
    x_acc = 0.5 * acc * (t1 - T_PREFIX) ** 2
    ex = _const((1.0, 0.0, 0.0), dt)
    x = jnp.where(t < t1, 0.5 * acc * tau**2,
                  jnp.where(t < t2, x_acc + v_max * (t - t1),
                            jnp.where(t < t3, x_acc + v_max * ACCEL_CRUISE + v_max * (t - t2) - 0.5 * acc * (t - t2) ** 2,
                                      2 * x_acc + v_max * ACCEL_CRUISE)))
    vx = jnp.where(t < t1, acc * tau, jnp.where(t < t2, v_max, jnp.where(t < t3, v_max - acc * (t - t2), 0.0)))
    ax = jnp.where(t < t1, acc, jnp.where(t < t2, 0.0, jnp.where(t < t3, -acc, 0.0)))
    return _after_prefix(ACCEL_START, t, _const(ACCEL_START, dt) + x * ex, vx * ex, ax * ex)


def _window_step(sp):
    return STEP_TIME, STEP_TIME + STEP_WINDOW


def _window_figure8(sp):
    return T_PREFIX + FIG8_RAMP, T_PREFIX + FIG8_RAMP + FIG8_LENGTH / sp.speed


def _entry_figure8(sp):
    return T_PREFIX, T_PREFIX + FIG8_RAMP


def _no_entry(sp):
    return 0.0, 0.0


def _window_square(sp):
    return T_PREFIX, T_PREFIX + square_perimeter(sp.corner_radius) / sp.speed


def _window_accel_brake(sp):
    t3 = accel_times(sp)[2]
    return t3, t3 + ACCEL_WINDOW


# ---------------------------------------------------------------------------- the registry
SETTLE_NONE, SETTLE_POSITION, SETTLE_SWING = 0, 1, 2  # which settling time a scenario reports (metrics)


@dataclass(frozen=True)
class ScenarioDef:
    """A scenario the loop can fly; registered in ``SCENARIOS`` under its name.

    reference: ``(sp, t) -> Reference`` (pure JAX, one vehicle; differentiable in ``t`` twice for
    the attitude feed-forward); window: ``sp -> (t0, t1)`` [s], the evaluation window (floats or
    arrays); default_speed [m/s]: a run's speed when none is given; start: the point the 3-s
    transition goes to; settle: ``SETTLE_POSITION`` (step metrics: settling, overshoot, steady-state
    error), ``SETTLE_SWING`` (swing settling after the window start) or ``SETTLE_NONE``; entry:
    ``sp -> (t0, t1)`` [s], the interval whose peaks are ``entry_max_swing_deg`` and
    ``entry_max_error_m`` (empty: NaN columns).
    """

    name: str
    reference: Callable
    window: Callable
    default_speed: float
    start: tuple
    settle: int = SETTLE_NONE
    entry: Callable = _no_entry


SCENARIOS: Registry[ScenarioDef] = Registry("scenario")
SCENARIOS.register("step", ScenarioDef("step", _reference_step, _window_step, 0.0, STEP_FROM, SETTLE_POSITION))
SCENARIOS.register("figure8", ScenarioDef("figure8", _reference_figure8, _window_figure8, 1.5, FIG8_START,
                                          entry=_entry_figure8))
SCENARIOS.register("square", ScenarioDef("square", _reference_square, _window_square,
                                         square_perimeter() / SQUARE_LOOP_TIME, (0.0, 0.0, SQUARE_Z)))
SCENARIOS.register("accel_brake", ScenarioDef("accel_brake", _reference_accel_brake, _window_accel_brake, 3.0,
                                              ACCEL_START, SETTLE_SWING))


def reference(scenario: Scenario | str, sp: ScenarioParams, t) -> Reference:
    """Desired UAV position, velocity, acceleration and yaw (0) at time ``t`` [s]."""
    return SCENARIOS.get(scenario).reference(sp, jnp.asarray(t))


def _select(index, outs):
    """The ``index``-th of structurally equal pytrees ``outs``, leaf by leaf (``lax.select_n``).

    Every scenario is evaluated and one is kept. Under ``vmap`` this is what ``lax.switch``
    becomes too, but its batched form measured 14x slower for the four references on the CPU
    (3.35 ms against 0.24 ms a step at batch 128), so the select is written out."""
    index = jnp.clip(jnp.asarray(index, jnp.int32), 0, len(outs) - 1)
    return jax.tree_util.tree_map(lambda *xs: jax.lax.select_n(index, *xs), *outs)


def _concrete(index) -> bool:
    return isinstance(index, (int, np.integer))


def reference_at(index, sp: ScenarioParams, t) -> Reference:
    """``reference`` of the scenario with registry index ``index`` (int32 batch data, or a Python
    int: then only that scenario is traced)."""
    t = jnp.asarray(t)
    if _concrete(index):
        return SCENARIOS.entries()[int(index)].reference(sp, t)
    return _select(index, [d.reference(sp, t) for d in SCENARIOS.entries()])


def window(scenario: Scenario | str, sp: ScenarioParams):
    """Evaluation window ``(t_start, t_end)`` [s] (SPEC section 6)."""
    return SCENARIOS.get(scenario).window(sp)


def _interval_at(field: str, index, sp: ScenarioParams, dtype):
    """A ``ScenarioDef`` interval (``window`` or ``entry``) of the scenario with registry index ``index``
    (batch data, or a Python int), as two arrays."""
    def of(d):
        return tuple(jnp.asarray(x, dtype) for x in getattr(d, field)(sp))

    if _concrete(index):
        return of(SCENARIOS.entries()[int(index)])
    return _select(index, [of(d) for d in SCENARIOS.entries()])


def window_at(index, sp: ScenarioParams, dtype=jnp.float32):
    """``window`` of the scenario with registry index ``index`` (batch data), as two arrays."""
    return _interval_at("window", index, sp, dtype)


def entry(scenario: Scenario | str, sp: ScenarioParams):
    """Entry interval ``(t0, t1)`` [s] of a scenario (empty where it has none)."""
    return SCENARIOS.get(scenario).entry(sp)


def entry_at(index, sp: ScenarioParams, dtype=jnp.float32):
    """``entry`` of the scenario with registry index ``index`` (batch data), as two arrays."""
    return _interval_at("entry", index, sp, dtype)


def settle_kind(index):
    """The ``settle`` code of the scenario with registry index ``index`` (batch data)."""
    if _concrete(index):
        return SCENARIOS.entries()[int(index)].settle
    return jnp.asarray([d.settle for d in SCENARIOS.entries()], jnp.int32)[index]


def horizon(scenario: Scenario | str, sp: ScenarioParams) -> float:
    """Simulated duration [s]: the end of the evaluation window."""
    return float(window(scenario, sp)[1])
