"""Robot: DH FK vs MuJoCo (C engine) and MJX, Jacobian vs autodiff, resolved-rate IK."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from jaxvs import geometry as g
from jaxvs.robot import IKConfig, check_joints, forward_kinematics, geometric_jacobian, ik_step, rv2aj, task_jacobian
from jaxvs.robot import kinematics as K
from jaxvs.robot import mjcf
from jaxvs.robot import mjx as M

DT = 1.0 / 30.0


def _random_q(rng, n, margin=0.0):
    lo, hi = rv2aj.LOWER_LIMITS + margin, rv2aj.UPPER_LIMITS - margin
    return rng.uniform(lo, hi, (n, 6))


@pytest.fixture(scope="module")
def mj():
    model = mujoco.MjModel.from_xml_path(str(mjcf.ASSET))
    return model, mujoco.MjData(model), model.site(M.CAMERA_SITE).id


def test_asset_is_generated_from_the_dh_table():
    assert mjcf.ASSET.read_text() == mjcf.build_mjcf(), "run `python -m jaxvs.robot.mjcf` to regenerate the asset"


def test_dh_fk_equals_mujoco_c_engine_and_mjx(mj):
    model, data, site = mj
    rng = np.random.default_rng(0)
    qs = _random_q(rng, 1000)
    ref = np.zeros((1000, 4, 4))
    for i, q in enumerate(qs):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        ref[i, :3, :3] = data.site_xmat[site].reshape(3, 3)
        ref[i, :3, 3] = data.site_xpos[site]
        ref[i, 3, 3] = 1.0
    with jax.enable_x64(True):
        dh = np.asarray(jax.jit(jax.vmap(forward_kinematics))(jnp.asarray(qs)))
        fk_mjx = M.make_forward_kinematics("mjx")
        via_mjx = np.asarray(jax.jit(jax.vmap(fk_mjx))(jnp.asarray(qs)))
    for T in (dh, via_mjx):
        assert np.max(np.abs(T[:, :3, 3] - ref[:, :3, 3])) < 1e-6  # m
        R_err = np.einsum("nji,njk->nik", T[:, :3, :3], ref[:, :3, :3])
        angle = np.arccos(np.clip((np.trace(R_err, axis1=1, axis2=2) - 1) / 2, -1, 1))
        assert np.max(angle) < 1e-6  # rad
    assert M.make_forward_kinematics("dh") is forward_kinematics


def test_mjcf_camera_matches_paper_intrinsics(mj):
    model, _, _ = mj
    cam = model.camera("eye")
    assert float(model.cam_fovy[cam.id]) == pytest.approx(2 * np.degrees(np.arctan(240 / 375)), abs=1e-9)
    assert model.nmocap == 1 and sum(model.site(i).name.startswith("marker") for i in range(model.nsite)) == 4
    assert 15.0 < model.body_mass.sum() < 30.0  # plausible RV-2AJ + carriage


def test_jacobian_equals_autodiff_of_fk():
    rng = np.random.default_rng(1)
    with jax.enable_x64(True):
        for q in _random_q(rng, 20):
            q = jnp.asarray(q)
            J = np.asarray(geometric_jacobian(q))
            dT = np.asarray(jax.jacfwd(forward_kinematics)(q))  # (4, 4, 6)
            R = np.asarray(forward_kinematics(q))[:3, :3]
            np.testing.assert_allclose(J[:3], dT[:3, 3, :], atol=1e-10)
            # Angular part: [w]x = dR/dq_j R^T.
            for j in range(6):
                W = dT[:3, :3, j] @ R.T
                np.testing.assert_allclose(J[3:, j], [W[2, 1], W[0, 2], W[1, 0]], atol=1e-10)
            Jt = np.asarray(task_jacobian(q))
            Jc = np.concatenate([R.T @ J[:3], R.T @ J[3:]])
            np.testing.assert_allclose(Jt, Jc[list(K.TASK_ROWS)], atol=1e-12)


def _body_twist(T0, T1, dt):
    """Realized camera-frame twist [v, w] over one step (log map of T0^-1 T1)."""
    D = np.linalg.inv(T0) @ T1
    w = np.asarray(g.matrix_to_rotvec(jnp.asarray(D[:3, :3])))
    return np.concatenate([D[:3, 3], w]) / dt


def test_ik_tracks_constant_task_twist_for_one_second():
    twist = np.array([0.02, -0.015, 0.01, np.deg2rad(5.0), np.deg2rad(4.0)])  # v [m/s], w_z, w_y [rad/s] (J3 away from its limit)
    with jax.enable_x64(True):
        step = jax.jit(lambda q: ik_step(q, jnp.asarray(twist), DT))
        fk = jax.jit(forward_kinematics)
        q = jnp.asarray(rv2aj.HOME)
        pos_err, ang_err = 0.0, 0.0
        for _ in range(30):
            q_next, qdot, info = step(q)
            xi = _body_twist(np.asarray(fk(q)), np.asarray(fk(q_next)), DT)
            realized = xi[list(K.TASK_ROWS)]
            pos_err += np.linalg.norm(realized[:3] - twist[:3]) * DT
            ang_err += np.linalg.norm(realized[3:] - twist[3:]) * DT
            assert float(info.speed_scale) == 1.0 and not np.any(np.asarray(info.at_limit))
            q = q_next
    print(f"1 s tracking error: {pos_err * 1000:.3f} mm, {np.degrees(ang_err):.4f} deg")
    assert pos_err < 1e-3 and np.degrees(ang_err) < 0.1


def test_ik_bounded_near_singularity():
    # Elbow stretched (J3 = 0) and wrist pitch folded to align J5 with J1: near singular.
    q = jnp.asarray(np.concatenate([[0.0], np.deg2rad([0.0, 0.0, 0.5, 0.0, 0.0])]))
    twist = jnp.array([0.0, 0.0, 0.1, 0.0, 0.0])  # along the stretched arm: the lost direction
    with jax.enable_x64(True):
        J = np.asarray(task_jacobian(q))
        pinv_rates = np.linalg.pinv(J) @ np.asarray(twist)
        q_next, qdot, info = ik_step(q, twist, DT)
    qdot = np.asarray(qdot)
    print("manipulability", float(info.manipulability), "damping", float(info.damping), "|qdot| DLS", np.abs(qdot).max(), "pinv", np.abs(pinv_rates).max())
    assert float(info.damping) > 0.0
    assert np.all(np.isfinite(qdot)) and np.all(np.abs(qdot) <= rv2aj.SPEED_LIMITS * (1 + 1e-9))
    assert np.abs(qdot).max() < np.abs(pinv_rates).max() / 5


def _random_twists(key, n_steps):
    """Smooth random task twists: 10 s of band-limited noise (5 cm/s, 14 deg/s std),
    large enough to drive the arm towards its limits."""
    knots = jax.random.normal(key, (11, 5)) * jnp.array([0.05, 0.05, 0.05, 0.25, 0.25])
    t = jnp.linspace(0, 10, n_steps)
    return jax.vmap(lambda c: jnp.interp(t, jnp.arange(11.0), c), in_axes=1, out_axes=1)(knots)


def _run_sequence(q0, twists, config):
    def body(q, tw):
        q, qdot, info = ik_step(q, tw, DT, config)
        return q, (q, qdot, info.uncontrolled_rate)

    _, (qs, qdots, wx) = jax.lax.scan(body, q0, twists)
    return qs, qdots, wx


def test_random_twist_sequences_respect_limits():
    """Random task twists from HOME (driven into the limits on purpose):
    joint positions and speeds stay within the limits, with the redundancy
    resolved and with the null space left idle."""
    keys = jax.random.split(jax.random.key(0), 16)
    twists = jax.vmap(lambda k: _random_twists(k, 300))(keys)
    q0 = jnp.asarray(rv2aj.HOME, jnp.float32)
    lo, hi = rv2aj.LOWER_LIMITS, rv2aj.UPPER_LIMITS
    idle = IKConfig(nullspace_gain=0.0, alignment_gain=0.0, alignment_weight=0.0, decouple_threshold=1e-12)
    for cfg in (IKConfig(), idle):
        qs, qdots, wx = jax.jit(jax.vmap(lambda tw: _run_sequence(q0, tw, cfg)))(twists)
        qs, qdots = np.asarray(qs), np.asarray(qdots)
        assert np.all(np.isfinite(qs)) and np.all(np.isfinite(np.asarray(wx)))
        assert np.all(qs >= lo - 1e-6) and np.all(qs <= hi + 1e-6)
        assert np.all(np.abs(qdots) <= rv2aj.SPEED_LIMITS * (1 + 1e-5))


def test_vmap_equals_single_calls():
    """A batch of 16 FK / IK calls (a vmap's correctness does not depend on
    its size) equals the calls one by one: in float64 to 1e-10 (the same
    arithmetic, batched), in float32 to its rounding (the null-space
    projection cancels: 6e-5 rad/s measured on rates of ~0.1-1)."""
    rng = np.random.default_rng(2)
    q_np = _random_q(rng, 4096, margin=0.05)
    tw_np = rng.normal(size=(4096, 5)) * 0.05
    keep = rng.choice(4096, 16, replace=False)  # the draws the tolerances were measured on
    q_np, tw_np, picks = q_np[keep], tw_np[keep], range(16)
    for dtype, atol_q, atol_qd in ((jnp.float64, 1e-12, 1e-10), (jnp.float32, 1e-5, 2e-4)):
        with jax.enable_x64(dtype == jnp.float64):
            qs, tw = jnp.asarray(q_np, dtype), jnp.asarray(tw_np, dtype)
            T_b = jax.jit(jax.vmap(forward_kinematics))(qs)
            q_b, qd_b, _ = jax.jit(jax.vmap(lambda q, t: ik_step(q, t, DT)))(qs, tw)
            single_fk = jax.jit(forward_kinematics)
            single_ik = jax.jit(lambda q, t: ik_step(q, t, DT))
            assert q_b.dtype == dtype
            for i in picks:
                np.testing.assert_allclose(np.asarray(T_b[i]), np.asarray(single_fk(qs[i])), rtol=0, atol=atol_q)
                q1, qd1, _ = single_ik(qs[i], tw[i])
                np.testing.assert_allclose(np.asarray(q_b[i]), np.asarray(q1), rtol=0, atol=atol_q)
                np.testing.assert_allclose(np.asarray(qd_b[i]), np.asarray(qd1), rtol=0, atol=atol_qd)


def test_ik_is_differentiable():
    with jax.enable_x64(True):
        def cost(tw):
            q, _, _ = ik_step(jnp.asarray(rv2aj.HOME), tw, DT)
            return jnp.sum(forward_kinematics(q)[:3, 3])

        tw = jnp.array([0.02, 0.01, -0.01, 0.05, 0.02])
        grad = np.asarray(jax.jit(jax.grad(cost))(tw))
        cost = jax.jit(cost)
        h = 1e-6
        fd = np.array([(float(cost(tw + h * e)) - float(cost(tw - h * e))) / (2 * h) for e in np.eye(5)])
    np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-9)


def test_bad_input():
    with pytest.raises(ValueError, match="J2=.*not in"):
        check_joints(np.array([0.0, 0.0, 3.0, 0.0, 0.0, 0.0]))
    with pytest.raises(ValueError, match="q must have shape"):
        check_joints(np.zeros(5))
    with pytest.raises(ValueError, match="finite"):
        check_joints(np.array([np.nan, 0, 0, 0, 0, 0.0]))
    with pytest.raises(FileNotFoundError, match="not found"):
        M.load_model("/no/such/asset.xml")
    with pytest.raises(ValueError, match="backend"):
        M.make_forward_kinematics("pinocchio")
    check_joints(rv2aj.HOME)  # the home configuration is valid


def test_malformed_asset(tmp_path):
    bad = tmp_path / "bad.xml"
    bad.write_text("<mujoco><worldbody><body></mujoco>")
    with pytest.raises(ValueError, match="cannot load MJCF"):
        M.load_model(bad)


def test_home_sees_exp1_target():
    """From HOME, the paper's Exp. I target pose (28 cm ahead, 9 / 6.5 cm off axis) is in view."""
    from jaxvs import camera as cam

    pose = jnp.array([0.09, 0.065, 0.28, np.deg2rad(-25.0), 0.0, 0.0])
    _, vis = cam.project(cam.paper_camera(), pose, cam.default_target())
    assert bool(jnp.all(vis))
