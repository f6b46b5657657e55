"""Per-rollout metrics accumulated inside the time loop (SPEC section 7).

``init()`` gives the carry, ``update(carry, ...)`` folds in one time step (running sums and
maxima only, so memory does not grow with the horizon), ``finalize(carry, ...)`` turns it into
the result columns. All angles are reported in degrees.

Definitions (our readings, also in ``docs/controllers.md``):

- evaluation-window metrics (rms error, maxima) use samples with ``t0 <= t < t1``;
- ``max_alpha2_rad``, ``max_tau_a1_nm``, ``max_tau_a2_nm``: the arm's largest joint-2 angle and
  applied joint torques in the window (Fig. 5e/f's envelope: 0.4 rad, 0.05 and 0.12 N m);
- ``entry_max_swing_deg``, ``entry_max_error_m``: peaks over the scenario's entry interval (the
  figure-8's speed ramp; NaN for scenarios without one);
- ``max_swing_all_deg``, ``tendon_stretch_max``, ``slack_fraction`` and the status use the whole run;
- step ``settling_time_s``: from the step until the UAV position stays within 5 % of the step
  size (distance to the target); ``overshoot_pct``: largest excursion past the target along the
  step direction, in % of the step size; ``steady_state_error_cm``: mean distance over the
  window's last 2 s;
- accel_brake ``settling_time_s``: from the end of braking until the swing angle stays at or
  under 5 % of its post-braking peak. The running "last time above 5 % of the peak so far" is
  exactly the offline value, because the peak itself is above 5 % of itself;
- never settled: ``settled = False`` and ``settling_time_s`` = the window length;
- estimator rollouts: ``mp_hat_final``, ``mp_hat_min``, ``mp_hat_max`` [kg] and
  ``rls_convergence_time_s``: from the start of the run until the estimate stays within 5 % of
  the true payload mass to the end (``rls_converged`` False and NaN if it does not); NaN / null
  without an estimator; ``rls_convergence_time_effective_s`` (``rls_converged_effective``) the same
  against ``mp_effective_kg``, the true total mass less the model's UAV and arm masses: the value a
  payload estimate converges to when those masses are drawn off their nominal (a 1-sigma m0 error
  of 5 % is 72 % of a 0.10-kg payload), with the same band (5 % of the true payload mass);
- ``diverged``: a non-finite state or |roll| or |pitch| past 90 deg; the rollout is frozen from
  then on (its metrics stop updating); ``left_domain``: Definition 1's domain left at some time.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from mjx_quadarm.loop.scenarios import SCENARIOS, SETTLE_POSITION, SETTLE_SWING, STEP_FROM, STEP_TO, Scenario
from mjx_quadarm.model.kinematics import swing_angle

SETTLE_FRACTION = 0.05
STEADY_STATE_TAIL = 2.0  # s
DOMAIN_TILT = np.pi / 6
DOMAIN_ALPHA2 = np.pi / 3
DOMAIN_SWING = np.pi / 3
DIVERGED_TILT = np.pi / 2


class MetricsCarry(NamedTuple):
    sse: jnp.ndarray  # sum of squared position errors in the window [m^2]
    ssq_swing: jnp.ndarray  # sum of squared swing angles in the window [rad^2] (smooth, for tuning)
    n_window: jnp.ndarray
    max_swing: jnp.ndarray  # [rad], window
    max_swing_all: jnp.ndarray  # [rad], whole run
    max_att: jnp.ndarray  # (3,) max |roll|, |pitch|, |yaw| [rad], window
    stretch_max: jnp.ndarray  # [m], whole run
    n_slack: jnp.ndarray
    n_steps: jnp.ndarray
    diverged: jnp.ndarray
    t_diverged: jnp.ndarray
    left_domain: jnp.ndarray
    t_left_domain: jnp.ndarray
    last_unsettled: jnp.ndarray  # last window time outside the settling band [s]
    peak: jnp.ndarray  # post-braking swing peak (accel_brake) [rad]
    overshoot: jnp.ndarray  # max signed excursion past the step target along its direction [m]
    ss_sum: jnp.ndarray  # sum of distances to the step target over the window's tail [m]
    ss_n: jnp.ndarray
    mp_hat: jnp.ndarray  # payload-mass estimate, last [kg] (NaN without an estimator)
    mp_hat_min: jnp.ndarray  # smallest and largest estimate over the run [kg]
    mp_hat_max: jnp.ndarray
    t_mp_outside: jnp.ndarray  # last time the estimate was outside 5 % of the truth [s]
    t_eff_outside: jnp.ndarray  # last time the estimate was outside 5 % of the effective payload mass [s]
    mp_effective: jnp.ndarray  # the true total mass less the model's UAV and arm masses [kg]
    max_alpha2: jnp.ndarray  # max |alpha2| in the window [rad]
    max_tau_joint: jnp.ndarray  # (2,) max |applied arm torque| in the window [N m]
    entry_swing: jnp.ndarray  # max swing in the scenario's entry interval [rad] (-inf: none)
    entry_error: jnp.ndarray  # max position error there [m]


def init(dtype=jnp.float32) -> MetricsCarry:
    z = jnp.zeros((), dtype)
    i = jnp.zeros((), jnp.int32)
    f = jnp.zeros((), bool)
    return MetricsCarry(z, z, i, z, z, jnp.zeros(3, dtype), z - jnp.inf, i, i, f, z + jnp.nan, f, z + jnp.nan,
                        z - jnp.inf, z, z - jnp.inf, z, i, z + jnp.nan, z + jnp.inf, z - jnp.inf, z - jnp.inf,
                        z - jnp.inf, z + jnp.nan, z, jnp.zeros(2, dtype), z - jnp.inf, z - jnp.inf)


ESTIMATE_BAND = 0.05  # an estimate within 5 % of the truth has converged (SPEC 7)


def update_estimate(c: MetricsCarry, t, m_hat, mp_true, mp_effective=None) -> MetricsCarry:
    """Fold in the payload-mass estimate at time ``t`` (only rollouts with an estimator call this).
    ``mp_effective``: the mass a payload estimate absorbs when the model's other masses are off (the
    true total less the model's UAV and arm masses); default ``mp_true``."""
    live = ~c.diverged
    mp_effective = mp_true if mp_effective is None else mp_effective
    outside = jnp.abs(m_hat - mp_true) > ESTIMATE_BAND * mp_true
    outside_eff = jnp.abs(m_hat - mp_effective) > ESTIMATE_BAND * mp_true
    return c._replace(mp_hat=jnp.where(live, m_hat, c.mp_hat),
                      mp_hat_min=jnp.where(live, jnp.minimum(c.mp_hat_min, m_hat), c.mp_hat_min),
                      mp_hat_max=jnp.where(live, jnp.maximum(c.mp_hat_max, m_hat), c.mp_hat_max),
                      t_mp_outside=jnp.where(live & outside, t, c.t_mp_outside),
                      t_eff_outside=jnp.where(live & outside_eff, t, c.t_eff_outside),
                      mp_effective=jnp.asarray(mp_effective, c.mp_effective.dtype))


def is_diverged(q, qd):
    finite = jnp.all(jnp.isfinite(q)) & jnp.all(jnp.isfinite(qd))
    return ~finite | (jnp.abs(q[3]) > DIVERGED_TILT) | (jnp.abs(q[4]) > DIVERGED_TILT)


def _settle_code(scenario):
    """A scenario (name or ``Scenario``) or its ``settle`` code (int or int32 array) as the code."""
    if isinstance(scenario, (str, Scenario)):
        return SCENARIOS.get(scenario).settle
    return scenario


def update(scenario, c: MetricsCarry, t, window, q, qd, p_ref, cable_length, lp, entry=None,
           tau_joint=None) -> MetricsCarry:
    """Fold in the sample at time ``t`` (measured ``q, q_dot``, reference position, cable length);
    ``entry``: the scenario's entry interval ``(t0, t1)`` (``scenarios.entry_at``; None: none);
    ``tau_joint``: the applied arm torques (None: zero).

    ``scenario``: a scenario name, or its ``settle`` code (``scenarios.settle_kind``: batch
    data, so one program serves rows of every scenario; each row's step or swing bookkeeping is
    selected by ``where``)."""
    settle = _settle_code(scenario)
    t0, t1 = window
    live = ~c.diverged
    diverged_now = live & is_diverged(q, qd)
    ok = live & ~diverged_now
    in_win = ok & (t >= t0) & (t < t1)
    in_entry = (ok & (t >= entry[0]) & (t < entry[1])) if entry is not None else jnp.zeros((), bool)
    q = jnp.where(jnp.isfinite(q), q, 0.0)
    err = q[0:3] - p_ref
    swing = swing_angle(q[8], q[9])
    att = jnp.abs(q[3:6])
    outside = (jnp.abs(q[3]) >= DOMAIN_TILT) | (jnp.abs(q[4]) >= DOMAIN_TILT) | (jnp.abs(q[7]) >= DOMAIN_ALPHA2) | (
        swing >= DOMAIN_SWING)
    left_now = ok & outside & ~c.left_domain
    stretch = jnp.where(jnp.isfinite(cable_length), cable_length - lp, 0.0)

    is_step = jnp.asarray(settle) == SETTLE_POSITION
    is_swing = jnp.asarray(settle) == SETTLE_SWING
    # step: distance to the target, excursion past it along the step, the window's tail
    target = jnp.asarray(STEP_TO, q.dtype)
    step = target - jnp.asarray(STEP_FROM, q.dtype)
    dist = jnp.linalg.norm(q[0:3] - target)
    excursion = jnp.dot(q[0:3] - target, step / jnp.linalg.norm(step))
    tail = is_step & in_win & (t >= t1 - STEADY_STATE_TAIL)
    overshoot = jnp.where(is_step & in_win, jnp.maximum(c.overshoot, excursion), c.overshoot)
    ss_sum, ss_n = c.ss_sum + jnp.where(tail, dist, 0.0), c.ss_n + tail.astype(jnp.int32)
    # accel_brake: the swing peak since the window started
    peak = jnp.where(is_swing & in_win, jnp.maximum(c.peak, swing), c.peak)
    unsettled = jnp.where(is_step, dist > SETTLE_FRACTION * jnp.linalg.norm(step),
                          is_swing & (swing > SETTLE_FRACTION * peak))

    return MetricsCarry(
        sse=c.sse + jnp.where(in_win, jnp.dot(err, err), 0.0),
        ssq_swing=c.ssq_swing + jnp.where(in_win, q[8] ** 2 + q[9] ** 2, 0.0),
        n_window=c.n_window + in_win.astype(jnp.int32),
        max_swing=jnp.where(in_win, jnp.maximum(c.max_swing, swing), c.max_swing),
        max_swing_all=jnp.where(ok, jnp.maximum(c.max_swing_all, swing), c.max_swing_all),
        max_att=jnp.where(in_win, jnp.maximum(c.max_att, att), c.max_att),
        stretch_max=jnp.where(ok, jnp.maximum(c.stretch_max, stretch), c.stretch_max),
        n_slack=c.n_slack + (ok & (stretch < -1e-6 * lp)).astype(jnp.int32),
        n_steps=c.n_steps + ok.astype(jnp.int32),
        diverged=c.diverged | diverged_now,
        t_diverged=jnp.where(diverged_now, t, c.t_diverged),
        left_domain=c.left_domain | left_now,
        t_left_domain=jnp.where(left_now, t, c.t_left_domain),
        last_unsettled=jnp.where(in_win & unsettled, t, c.last_unsettled),
        peak=peak, overshoot=overshoot, ss_sum=ss_sum, ss_n=ss_n,
        mp_hat=c.mp_hat, mp_hat_min=c.mp_hat_min, mp_hat_max=c.mp_hat_max, t_mp_outside=c.t_mp_outside,
        t_eff_outside=c.t_eff_outside, mp_effective=c.mp_effective,
        max_alpha2=jnp.where(in_win, jnp.maximum(c.max_alpha2, jnp.abs(q[7])), c.max_alpha2),
        max_tau_joint=c.max_tau_joint if tau_joint is None else jnp.where(
            in_win, jnp.maximum(c.max_tau_joint, jnp.abs(jnp.where(jnp.isfinite(tau_joint), tau_joint, 0.0))),
            c.max_tau_joint),
        entry_swing=jnp.where(in_entry, jnp.maximum(c.entry_swing, swing), c.entry_swing),
        entry_error=jnp.where(in_entry, jnp.maximum(c.entry_error, jnp.linalg.norm(err)), c.entry_error),
    )


def finalize(scenario: Scenario, c: MetricsCarry, window, dt: float) -> dict:
    """Result columns (SPEC section 7) of one rollout from its final carry (NumPy scalars)."""
    g = {k: np.asarray(v) for k, v in c._asdict().items()}
    t0, t1 = (float(x) for x in window)
    deg = np.degrees
    out = {
        "rms_error_m": float(np.sqrt(g["sse"] / g["n_window"])) if g["n_window"] > 0 else np.nan,
        "rms_swing_deg": float(deg(np.sqrt(g["ssq_swing"] / g["n_window"]))) if g["n_window"] > 0 else np.nan,
        "max_swing_deg": float(deg(g["max_swing"])),
        "max_swing_all_deg": float(deg(g["max_swing_all"])),
        "max_roll_deg": float(deg(g["max_att"][0])),
        "max_pitch_deg": float(deg(g["max_att"][1])),
        "max_yaw_deg": float(deg(g["max_att"][2])),
        "settling_time_s": np.nan,
        "settled": None,
        "overshoot_pct": np.nan,
        "steady_state_error_cm": np.nan,
        "tendon_stretch_max": float(g["stretch_max"]),
        "slack_fraction": float(g["n_slack"] / max(int(g["n_steps"]), 1)),
        "window_s": t1 - t0,
        "max_alpha2_rad": float(g["max_alpha2"]),
        "max_tau_a1_nm": float(g["max_tau_joint"][0]),
        "max_tau_a2_nm": float(g["max_tau_joint"][1]),
        "entry_max_swing_deg": float(deg(g["entry_swing"])) if np.isfinite(g["entry_swing"]) else np.nan,
        "entry_max_error_m": float(g["entry_error"]) if np.isfinite(g["entry_error"]) else np.nan,
    }
    settle = SCENARIOS.get(scenario).settle
    if settle in (SETTLE_POSITION, SETTLE_SWING):
        last = float(g["last_unsettled"])
        settled = bool(last < t1 - 1.5 * dt) and not bool(g["diverged"])
        out["settled"] = settled
        out["settling_time_s"] = (max(last + dt - t0, 0.0) if np.isfinite(last) else 0.0) if settled else t1 - t0
    if settle == SETTLE_POSITION:
        size = float(np.linalg.norm(np.subtract(STEP_TO, STEP_FROM)))
        out["overshoot_pct"] = float(max(float(g["overshoot"]), 0.0) / size * 100.0)
        out["steady_state_error_cm"] = float(g["ss_sum"] / g["ss_n"] * 100.0) if g["ss_n"] > 0 else np.nan
    est = bool(np.isfinite(g["mp_hat"]))
    out["mp_hat_final"] = float(g["mp_hat"]) if est else np.nan
    out["mp_hat_min"] = float(g["mp_hat_min"]) if est else np.nan
    out["mp_hat_max"] = float(g["mp_hat_max"]) if est else np.nan
    last_out = float(g["t_mp_outside"])
    converged = est and not bool(g["diverged"]) and last_out < float(g["n_steps"]) * dt - 1.5 * dt
    out["rls_converged"] = converged if est else None
    out["rls_convergence_time_s"] = (max(last_out + dt, 0.0) if np.isfinite(last_out) else 0.0) if converged \
        else np.nan
    last_eff = float(g["t_eff_outside"])
    conv_eff = est and not bool(g["diverged"]) and last_eff < float(g["n_steps"]) * dt - 1.5 * dt
    out["mp_effective_kg"] = float(g["mp_effective"]) if est else np.nan
    out["rls_converged_effective"] = conv_eff if est else None
    out["rls_convergence_time_effective_s"] = (max(last_eff + dt, 0.0) if np.isfinite(last_eff) else 0.0) \
        if conv_eff else np.nan
    if g["diverged"]:
        out["status"], out["status_time_s"] = "diverged", float(g["t_diverged"])
    elif g["left_domain"]:
        out["status"], out["status_time_s"] = "left_domain", float(g["t_left_domain"])
    else:
        out["status"], out["status_time_s"] = "ok", np.nan
    return out
