import jax
import jax.numpy as jnp
import numpy as np

from mjx_quadarm.loop import metrics as M
from mjx_quadarm.loop.scenarios import STEP_FROM, STEP_TO, Scenario


def _fold(scenario, ts, qs, p_ref, window, lengths=None, lp=1.0):
    c = M.init(jnp.float64)
    update = jax.jit(M.update, static_argnums=0)  # (eager dispatch of thousands of updates is slow)
    for i, t in enumerate(ts):
        L = lp if lengths is None else lengths[i]
        c = update(scenario, c, jnp.asarray(t), tuple(jnp.asarray(w) for w in window), jnp.asarray(qs[i]),
                   jnp.zeros(10), jnp.asarray(p_ref[i]), jnp.asarray(L), jnp.asarray(lp))
    return M.finalize(scenario, c, window, ts[1] - ts[0])


def test_rms_and_maxima_over_window_only(x64):
    ts = np.arange(0, 10, 0.01)
    qs = np.zeros((len(ts), 10))
    qs[:, 0] = 0.1  # 10 cm error everywhere
    qs[ts < 2, 0] = 5.0  # huge error outside the window
    qs[:, 3] = np.where(ts > 5, 0.2, 0.0)
    qs[:, 8] = np.where((ts > 6) & (ts < 7), 0.3, 0.0)
    out = _fold(Scenario.FIGURE8, ts, qs, np.zeros((len(ts), 3)), (2.0, 10.0))
    assert abs(out["rms_error_m"] - 0.1) < 1e-12
    assert abs(out["max_roll_deg"] - np.degrees(0.2)) < 1e-9
    assert abs(out["max_swing_deg"] - np.degrees(0.3)) < 1e-9
    assert out["status"] == "ok"


def test_accel_brake_settling_matches_offline_definition(x64):
    ts = np.arange(0.0, 30.0, 0.01)
    swing = np.where(ts < 5, 0.0, 0.8 * np.exp(-(ts - 5) / 3.0) * np.abs(np.cos(2 * (ts - 5))) + 1e-3)
    qs = np.zeros((len(ts), 10))
    qs[:, 8] = swing
    out = _fold(Scenario.ACCEL_BRAKE, ts, qs, np.zeros((len(ts), 3)), (5.0, 30.0))
    win = ts >= 5
    peak = swing[win].max()
    last = ts[win][swing[win] > 0.05 * peak].max()
    assert out["settled"] is True
    assert abs(out["settling_time_s"] - (last + 0.01 - 5.0)) < 1e-9
    # never settling within the window
    qs[:, 8] = np.where(ts < 5, 0.0, 0.5)
    qs[-1, 8] = 0.6
    out = _fold(Scenario.ACCEL_BRAKE, ts, qs, np.zeros((len(ts), 3)), (5.0, 30.0))
    assert out["settled"] is False and out["settling_time_s"] == 25.0


def test_step_metrics(x64):
    ts = np.arange(0.0, 25.0, 0.01)
    a, b = np.array(STEP_FROM), np.array(STEP_TO)
    frac = np.where(ts < 5, 0.0, 1 - np.exp(-(ts - 5) / 0.5) * np.cos(3 * (ts - 5)))
    qs = np.zeros((len(ts), 10))
    qs[:, 0:3] = a + frac[:, None] * (b - a) + np.array([0.0, 0.0, 0.01])
    out = _fold(Scenario.STEP, ts, qs, np.where(ts[:, None] < 5, a, b), (5.0, 25.0))
    step = np.linalg.norm(b - a)
    dist = np.linalg.norm(qs[:, 0:3] - b, axis=1)
    win = ts >= 5
    last = ts[win][dist[win] > 0.05 * step].max()
    assert abs(out["settling_time_s"] - (last + 0.01 - 5)) < 1e-9
    exc = ((qs[:, 0:3] - b) @ ((b - a) / step))[win].max()
    assert abs(out["overshoot_pct"] - exc / step * 100) < 1e-9
    assert abs(out["steady_state_error_cm"] - 1.0) < 1e-6


def test_divergence_and_domain_status(x64):
    ts = np.arange(0.0, 3.0, 0.01)
    qs = np.zeros((len(ts), 10))
    qs[ts >= 1.0, 8] = 1.2  # swing past pi/3: left the domain
    qs[ts >= 2.0, 3] = np.nan  # then non-finite
    out = _fold(Scenario.FIGURE8, ts, qs, np.zeros((len(ts), 3)), (0.0, 3.0))
    assert out["status"] == "diverged" and abs(out["status_time_s"] - 2.0) < 1e-9
    qs[ts >= 2.0, 3] = 0.0
    out = _fold(Scenario.FIGURE8, ts, qs, np.zeros((len(ts), 3)), (0.0, 3.0))
    assert out["status"] == "left_domain" and abs(out["status_time_s"] - 1.0) < 1e-9


def test_stretch_and_slack(x64):
    ts = np.arange(0.0, 1.0, 0.01)
    lengths = np.where(ts < 0.5, 1.0, 0.9)
    lengths[10] = 1.004
    out = _fold(Scenario.FIGURE8, ts, np.zeros((len(ts), 10)), np.zeros((len(ts), 3)), (0.0, 1.0), lengths, 1.0)
    assert abs(out["tendon_stretch_max"] - 0.004) < 1e-12
    assert abs(out["slack_fraction"] - 0.5) < 1e-12
