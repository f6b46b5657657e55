"""The mcg law's two swing channels and five modes (SPEC section 5): the arm channel of eq. 11 with
joint-1 swing-plane steering, and per-channel saturation. In float32, the sweeps' precision (the
identities asserted here are exact in any precision: the same operations on the same lanes)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_quadarm.control import arm_channel as A
from mjx_quadarm.control import laws as C
from mjx_quadarm.model import dynamics as dyn
from mjx_quadarm.model import kinematics as kin
from mjx_quadarm.loop import scenarios as T
from mjx_quadarm.control.attitude import desired_rotation
from mjx_quadarm.model.params import nominal_params

MODES = {m: C.mode_index(m) for m in C.SWING_MODES}


def _inputs():
    """A near-hover state on the figure-8 with a swinging payload and joint 2 off zero, the reference
    there and its attitude feed-forward (every channel acts, none saturates)."""
    p = nominal_params()
    sp = T.make_params("figure8", 1.5)
    ref = T.reference("figure8", sp, jnp.asarray(7.3))
    eta_ref = kin.euler_from_R(desired_rotation(ref.a + jnp.array([0.0, 0.0, p.vehicle.g]), ref.yaw))
    q = jnp.concatenate([ref.p + jnp.array([0.05, -0.03, 0.02]), eta_ref + jnp.array([0.01, -0.01, 0.0]),
                         jnp.array([0.4, 0.1, 0.15, -0.2])])
    qd = jnp.concatenate([ref.v, jnp.array([0.02, -0.02, 0.0, 0.2, -0.3, 0.4, 0.5])])
    ff = C.AttitudeFF(jnp.array([0.01, -0.02, 0.0]), jnp.zeros(3))
    return p, q, qd, ref, ff


_LAW = jax.jit(jax.vmap(C.mcg_law, in_axes=(0, None, 0, None, None, None, None, 0)))  # one compile serves all


def _batched(gains_list, act_list, modes, p, q, qd, ref, ff):
    """The law with ``mode`` as int32 batch data (as in a sweep), one lane per (gains, act, mode),
    padded to three lanes so that every test reuses one compiled program."""
    pad = 3 - len(modes)
    gains_list, act_list, modes = gains_list + gains_list[-1:] * pad, act_list + act_list[-1:] * pad, modes + modes[-1:] * pad
    G = jax.tree_util.tree_map(lambda *x: jnp.stack([jnp.asarray(v, jnp.float32) for v in x]), *gains_list)
    Act = jax.tree_util.tree_map(lambda *x: jnp.stack([jnp.asarray(v) for v in x]), *act_list)
    return _LAW(G, p.vehicle, Act, ref, ff, q, qd, jnp.asarray([MODES[m] for m in modes], jnp.int32))


def test_coop_with_arm_gain_zero_equals_uav_exactly():
    p, q, qd, ref, ff = _inputs()
    g0, g1 = C.mcg_gains()._replace(k_arm=0.0), C.mcg_gains()
    u, info = _batched([g0, g0, g1], [p.actuator] * 3, ["uav", "coop", "coop"], p, q, qd, ref, ff)
    np.testing.assert_array_equal(u[1], u[0])
    np.testing.assert_array_equal(info.a_cmd[1], info.a_cmd[0])
    assert np.abs(np.asarray(u[2] - u[0])).max() > 1e-6  # the channel on: a different command


def test_arm_mode_leaves_platform_accelerations_as_none():
    p, q, qd, ref, ff = _inputs()
    g = C.mcg_gains()
    u, info = _batched([g, g], [p.actuator] * 2, ["none", "arm"], p, q, qd, ref, ff)
    np.testing.assert_array_equal(info.a_cmd[1][0:6], info.a_cmd[0][0:6])
    assert abs(float(info.delta_arm[1])) > 1e-3  # eq. 11 acts
    assert np.abs(np.asarray(info.a_cmd[1][6:8] - info.a_cmd[0][6:8])).min() > 1e-6  # on both joints (steering)
    assert float(info.delta_norm[1]) == 0.0  # no platform correction


def test_wls_is_the_literal_eq31_with_one_scale():
    """wls corrects all eight columns (arm included) and its scale covers the arm torques."""
    p, q, qd, ref, ff = _inputs()
    g = C.mcg_gains()
    u, info = _batched([g, g], [p.actuator] * 2, ["uav", "wls"], p, q, qd, ref, ff)
    assert float(info.delta_arm[1]) == 0.0 and float(info.shaping_arm[1]) == 1.0  # no arm channel
    tight = p.actuator._replace(tau_joint_max=1e-9)
    u2, info2 = _batched([g, g], [tight] * 2, ["uav", "wls"], p, q, qd, ref, ff)
    assert float(info2.shaping[1]) == 0.0  # the single scale: a saturated joint removes the whole correction
    assert float(info2.shaping[0]) == float(info.shaping[0]) > 0.0  # uav's does not look at the joints


@pytest.mark.parametrize("beta", [0.3, 1.2, -2.0, 2.9])
@pytest.mark.parametrize("psi", [0.0, 0.4])
def test_steering_targets_the_swing_plane_mod_pi(beta, psi):
    """A planar swing at world azimuth beta (any phase of its cycle, any starting joint angle): joint 1's
    target puts joint 2's stroke in the swing plane, alpha1 = beta - psi (mod pi); no swing: it stays."""
    p = nominal_params()
    g = C.mcg_gains()
    omega = np.sqrt(p.vehicle.g / p.vehicle.lp)
    amp = np.radians(10.0)
    e = np.array([np.cos(beta), np.sin(beta)])  # horizontal direction of the payload's offset
    for phase in np.linspace(0.0, 2 * np.pi, 7, endpoint=False):
        for alpha1 in (-2.5, 0.0, 1.0, 4.0):
            offset = amp * np.sin(phase) * e * p.vehicle.lp
            offset_dot = amp * omega * np.cos(phase) * e * p.vehicle.lp
            # swing angles of that offset: h = -l_p [sin ty cos tx, -sin tx]
            def angles(h):
                tx = np.arcsin(h[1] / p.vehicle.lp)
                ty = np.arcsin(-h[0] / (p.vehicle.lp * np.cos(tx)))
                return np.array([tx, ty])
            th = angles(offset)
            th_dot = (angles(offset + 1e-7 * offset_dot) - angles(offset - 1e-7 * offset_dot)) / 2e-7
            q = jnp.zeros(10).at[5].set(psi).at[6].set(alpha1).at[8:10].set(th)
            target, w = A.steering(g, p.vehicle, q, jnp.asarray(th), jnp.asarray(th_dot))
            assert float(w) == 1.0
            err = float(target) - (beta - psi)
            assert abs(err - np.pi * np.round(err / np.pi)) < 1e-5
            assert abs(float(target) - alpha1) <= np.pi / 2 + 1e-5  # the nearest of the two
    q = jnp.zeros(10).at[6].set(0.7)
    target, w = A.steering(g, p.vehicle, q, jnp.zeros(2), jnp.zeros(2))
    assert float(w) == 0.0 and float(target) == float(np.float32(0.7))


def test_eq11_damps_through_joint2():
    """Eq. 11's joint-2 acceleration, fed through the unactuated dynamics (eq. 25), changes the swing
    acceleration by -M_uu^-1 P (K_D,u theta_dot): against the swing rate, in the arm column's direction."""
    p = nominal_params()
    q = jnp.zeros(10).at[7].set(0.05).at[6].set(0.3)
    M = dyn.mass_matrix(p.vehicle, q)
    g = C.mcg_gains()
    theta_dot = jnp.array([0.2, -0.5])
    d = A.eq11_accel(g, p.vehicle, M[8:, :8], jnp.zeros(2), theta_dot)
    assert float(d[0]) == 0.0 and float(d[1]) != 0.0
    dqdd_u = -jnp.linalg.solve(M[8:, 8:], M[8:, 7] * d[1])
    assert float(jnp.dot(dqdd_u, M[8:, 8:] @ theta_dot)) < 0.0  # removes swing energy


def test_saturation_is_per_channel():
    """A saturated arm torque leaves the platform correction as it is; a saturated platform (no tilt
    room) leaves the arm correction as it is."""
    p, q, qd, ref, ff = _inputs()
    g = C.mcg_gains()
    tight = p.actuator._replace(tau_joint_max=1e-9)
    u, info = _batched([g, g], [p.actuator, tight], ["coop", "coop"], p, q, qd, ref, ff)
    assert float(info.shaping_arm[1]) == 0.0 and float(info.shaping_arm[0]) > 0.0
    assert float(info.shaping[1]) == float(info.shaping[0]) > 0.0
    np.testing.assert_array_equal(info.a_cmd[1][0:6], info.a_cmd[0][0:6])
    no_tilt = g._replace(tilt_max=1e-6)
    u, info = _batched([g, no_tilt], [p.actuator] * 2, ["coop", "coop"], p, q, qd, ref, ff)
    assert float(info.shaping[1]) == 0.0 and float(info.shaping[0]) > 0.0
    assert float(info.delta_arm[1]) == float(info.delta_arm[0]) != 0.0
