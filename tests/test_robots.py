"""Robots as data: a second robot (a UR5e from its published DH parameters)
through FK (against MuJoCo), the camera Jacobian (against finite
differences), the closed loop and evaluate (tune: tests/test_controllers.py);
MJCF-loaded robots; bad descriptions refused."""

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxvs import control as C
from jaxvs import sim
from jaxvs.robot import RV2AJ, UR5E, Robot, camera_jacobian, forward_kinematics
from jaxvs.sim import scenarios as S
from jaxvs.robot.mjcf import chain_mjcf

SCALE = np.array([100.0, 100.0, 100.0, 180 / np.pi, 180 / np.pi])


def test_ur5e_fk_matches_mujoco_and_its_asset_is_its_description():
    import mujoco

    assert Path(UR5E.mjcf).read_text() == chain_mjcf(UR5E)  # the asset is generated from the DH table
    model = mujoco.MjModel.from_xml_path(UR5E.mjcf)
    data = mujoco.MjData(model)
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, UR5E.camera_site)
    rng = np.random.default_rng(0)
    qs = rng.uniform(np.asarray(UR5E.lower) / 2, np.asarray(UR5E.upper) / 2, size=(200, 6))
    with jax.enable_x64(True):
        T = np.asarray(jax.jit(jax.vmap(lambda q: forward_kinematics(q, UR5E)))(jnp.asarray(qs)))
        J = np.asarray(jax.jit(lambda q: camera_jacobian(q, robot=UR5E))(jnp.asarray(qs[0])))
        # The camera Jacobian against central differences of FK (camera-frame twist).
        h = 1e-6
        fd = np.zeros((6, 6))
        T0 = T[0]
        for j in range(6):
            dq = np.zeros(6)
            dq[j] = h
            Tp, Tm = (np.asarray(forward_kinematics(jnp.asarray(qs[0] + s * dq), UR5E)) for s in (1, -1))
            v = T0[:3, :3].T @ (Tp[:3, 3] - Tm[:3, 3]) / (2 * h)
            W = T0[:3, :3].T @ (Tp[:3, :3] - Tm[:3, :3]) / (2 * h)  # R^T dR = [w]x in the camera frame
            fd[:, j] = np.concatenate([v, [W[2, 1], W[0, 2], W[1, 0]]])
    np.testing.assert_allclose(J, fd, atol=1e-8)
    for q, Tq in zip(qs, T):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        np.testing.assert_allclose(Tq[:3, 3], data.site_xpos[site], atol=1e-10)
        np.testing.assert_allclose(Tq[:3, :3], data.site_xmat[site].reshape(3, 3), atol=1e-10)
    T_home = np.asarray(forward_kinematics(jnp.asarray(UR5E.home), UR5E))
    np.testing.assert_allclose(T_home[:3, 2], [0, 0, -1], atol=1e-6)  # HOME looks straight down, like the RV-2AJ's


@pytest.fixture(scope="module")
def ur5e_cfg():
    return sim.default_sim_config(robot=UR5E)


@pytest.mark.slow
def test_the_loop_and_evaluate_run_on_the_ur5e(ur5e_cfg):
    g = C.paper_gains("sat")
    tr = S.for_robot(S.exp1(5.0), UR5E)
    trace = jax.jit(sim.rollout)(g, ur5e_cfg, tr, jax.random.key(0))
    final = np.abs(np.asarray(trace.e_true)[-15:]).mean(0) * SCALE
    assert np.all(final < [0.5, 0.5, 0.5, 1.5, 2.0]) and bool(np.all(np.asarray(trace.measured)))
    q = np.asarray(trace.q)
    assert np.abs(q[-1] - np.asarray(UR5E.home)).max() > 0.05  # the UR5e's joints moved (not the RV-2AJ's chain)
    # The same target motion relative to the camera as for the RV-2AJ: Exp. I's first frame.
    np.testing.assert_allclose(np.asarray(trace.true_relative[0]), S.EXP1_INITIAL, atol=1e-5)
    trajs = S.for_robot(S.random_smooth_batch(jax.random.split(jax.random.key(1), 4), 60), UR5E)
    res = sim.evaluate(g, ur5e_cfg, trajs, jax.random.split(jax.random.key(2), 4))
    assert res.aggregate["n_valid"] == 4
    assert float(np.min(res.per_run["joint_limit_margin"])) > 1.0  # the UR5e's +-360 deg range, not the RV-2AJ's
    with pytest.raises(ValueError, match="trajectories: the robot cannot reach"):  # placed for the RV-2AJ, not this arm
        far = S.Trajectory(world_poses=np.asarray(trajs.world_poses) + np.array([3.0, 0, 0, 0, 0, 0], np.float32),
                           initial_relative=trajs.initial_relative)
        sim.evaluate(g, ur5e_cfg, far, jax.random.split(jax.random.key(2), 4))


# tune(..., robot=UR5E) runs in tests/test_controllers.py (with the user's controller: one compile for both).


def test_bad_robot_descriptions_are_refused(tmp_path):
    good = dataclasses.asdict(UR5E)
    for change, match in ((dict(joint_names=UR5E.joint_names[:5]), "Robot.joint_names must have one entry per joint"),
                          (dict(lower=(0.0,) * 6, upper=(0.0,) * 6), "Robot.lower must be below Robot.upper"),
                          (dict(home=(7.0,) + UR5E.home[1:]), "Robot.home is outside the joint limits on \\['shoulder_pan'\\]"),
                          (dict(joint_types=("revolute",) * 5 + ("ball",)), "joint_types\\[5\\]"),
                          (dict(roll_joint=9), "roll_joint"),
                          (dict(speed=(0.0,) * 6), "Robot.speed")):
        with pytest.raises(ValueError, match=match):
            Robot(**{**good, **change})
    with pytest.raises(ValueError, match="robot must be a jaxvs.robot.Robot"):
        sim.default_sim_config(robot="ur5e")
    # An MJCF without the camera site, for the MJX backend.
    bad = tmp_path / "no_site.xml"
    bad.write_text(chain_mjcf(UR5E).replace(f'name="{UR5E.camera_site}"', 'name="elsewhere"'))
    from jaxvs.robot.mjx import load_model

    with pytest.raises(ValueError, match="has no site named 'camera_optical'"):
        load_model(bad)
    assert RV2AJ.n_joints == UR5E.n_joints == 6 and hash(UR5E) != hash(RV2AJ)


@pytest.mark.slow
def test_a_robot_loaded_from_mjcf_is_its_dh_twin_and_servos(tmp_path):
    """Robot.from_mjcf reads the chain (origins, axes, limits, camera site,
    the "home" keyframe) from an MJCF; on both bundled assets its FK and
    camera Jacobian equal the DH description's, and the loop runs on it."""
    from jaxvs.robot.description import ASSETS

    ur = Robot.from_mjcf(UR5E.mjcf, speed=UR5E.speed, roll_joint=5)
    rv = Robot.from_mjcf(ASSETS / "rv2aj_gantry.xml", speed=RV2AJ.speed, roll_joint=5, ik_weights=RV2AJ.ik_weights,
                         home=RV2AJ.home)
    assert ur.joint_names == UR5E.joint_names and np.allclose(ur.home, UR5E.home) and ur.origins is not None
    rng = np.random.default_rng(3)
    with jax.enable_x64(True):
        for loaded, ref in ((ur, UR5E), (rv, RV2AJ)):
            lo, hi = np.asarray(ref.lower), np.asarray(ref.upper)
            for q in rng.uniform(0.5 * lo, 0.5 * hi, size=(10, 6)):
                q = jnp.asarray(q)
                np.testing.assert_allclose(np.asarray(forward_kinematics(q, loaded)), np.asarray(forward_kinematics(q, ref)), atol=1e-12)
                np.testing.assert_allclose(np.asarray(camera_jacobian(q, robot=loaded)), np.asarray(camera_jacobian(q, robot=ref)),
                                           atol=1e-12)
    trajs = S.for_robot(S.random_smooth_batch(jax.random.split(jax.random.key(4), 2), 30), ur)
    res = sim.evaluate(C.paper_gains("sat"), sim.default_sim_config(robot=ur), trajs, jax.random.split(jax.random.key(5), 2))
    assert res.aggregate["n_valid"] == 2
    text = chain_mjcf(UR5E)
    for broken, match in ((text.replace(f'name="{UR5E.camera_site}"', 'name="lens"'), "has no site named 'camera_optical'"),
                          (text.replace('range="-6.28318530717959 6.28318530717959"/>', '/>', 1), "joint 0 needs a range")):
        path = tmp_path / "broken.xml"
        path.write_text(broken)
        with pytest.raises(ValueError, match=match):
            Robot.from_mjcf(path, speed=UR5E.speed)
    with pytest.raises(FileNotFoundError):
        Robot.from_mjcf(tmp_path / "missing.xml", speed=UR5E.speed)


def test_the_rv2aj_urdf_is_its_dh_chain_and_mujocos():
    """The shipped URDF (written from the DH table) through MuJoCo's URDF compiler: the loop's forward
    kinematics of it, MuJoCo's own of it and of the MJCF asset, against the DH chain, in float64."""
    import mujoco

    from jaxvs.robot import RV2AJ, Robot, mjcf, rv2aj
    from jaxvs.robot.kinematics import link_frames
    from jaxvs.robot.urdf import RV2AJ_URDF, load_urdf_model, rv2aj_urdf

    assert RV2AJ_URDF.read_text() == rv2aj_urdf(), "write it again: RV2AJ_URDF.write_text(rv2aj_urdf())"
    robot = Robot.from_urdf(RV2AJ_URDF, speed=rv2aj.SPEED_LIMITS, home=rv2aj.HOME, name=RV2AJ.name)
    assert robot.joint_names == RV2AJ.joint_names and robot.joint_types == RV2AJ.joint_types
    np.testing.assert_allclose(robot.lower, RV2AJ.lower, atol=1e-12)
    np.testing.assert_allclose(robot.upper, RV2AJ.upper, atol=1e-12)
    urdf_model, mjcf_model = load_urdf_model(RV2AJ_URDF), mujoco.MjModel.from_xml_path(str(mjcf.ASSET))
    engines = [(urdf_model, "body", urdf_model.body("camera_optical").id), (mjcf_model, "site", mjcf_model.site("camera_optical").id)]
    data = [mujoco.MjData(m) for m, _, _ in engines]
    rng = np.random.default_rng(1)
    qs = rng.uniform(np.asarray(RV2AJ.lower), np.asarray(RV2AJ.upper), (100, 6))
    worst = {"loop": 0.0, "mujoco urdf": 0.0, "mujoco mjcf": 0.0}
    with jax.enable_x64(True):
        dh = np.asarray(jax.jit(jax.vmap(lambda q: link_frames(q, RV2AJ)[-1]))(qs))
        ours = np.asarray(jax.jit(jax.vmap(lambda q: link_frames(q, robot)[-1]))(qs))
    for k, q in enumerate(qs):
        worst["loop"] = max(worst["loop"], np.abs(ours[k] - dh[k]).max())
        for (model, kind, i), d, label in zip(engines, data, ("mujoco urdf", "mujoco mjcf")):
            d.qpos[:] = q
            mujoco.mj_kinematics(model, d)
            pos, mat = (d.xpos[i], d.xmat[i]) if kind == "body" else (d.site_xpos[i], d.site_xmat[i])
            worst[label] = max(worst[label], np.abs(pos - dh[k][:3, 3]).max(), np.abs(mat.reshape(3, 3) - dh[k][:3, :3]).max())
    assert max(worst.values()) < 1e-9, worst


def test_bad_urdf_files_are_refused(tmp_path):
    from jaxvs.robot import Robot, rv2aj
    from jaxvs.robot.urdf import rv2aj_urdf

    text = rv2aj_urdf()
    cases = {"nocam.urdf": (text.replace('"camera_optical"', '"eye"'), "no link named 'camera_optical'"),
             "junk.urdf": ("<robot><link", "cannot parse URDF"),
             "root.urdf": ("<model/>", "root element must be <robot>"),
             "five.urdf": (text.replace('type="revolute"', 'type="fixed"', 1), "must have 6 hinge or slide joints")}
    for name, (content, match) in cases.items():
        (tmp_path / name).write_text(content)
        with pytest.raises(ValueError, match=match):
            Robot.from_urdf(tmp_path / name, speed=rv2aj.SPEED_LIMITS)
    with pytest.raises(FileNotFoundError):
        Robot.from_urdf(tmp_path / "none.urdf", speed=rv2aj.SPEED_LIMITS)
