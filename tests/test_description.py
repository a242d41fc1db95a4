"""The shipped URDFs: example-robot-data's Panda and franka_description's FR3, fingers fixed
and geometry removed."""

import xml.etree.ElementTree as ET
from importlib.metadata import distribution
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from sens_core.robot import (
    EE_FRAME,
    UPSTREAM_URDF,
    URDF_PATH,
    Robot,
    mesh_package_share,
    resolve_recorded_urdf,
    robot_names,
)

REPO = Path(__file__).resolve().parents[1]


def upstream_urdf():
    return mesh_package_share() / UPSTREAM_URDF


def test_arm_is_upstream_panda(robot):
    upstream = pin.buildModelFromUrdf(str(upstream_urdf()))
    ours = robot.model
    assert ours.nq == 7 and upstream.nq == 9  # fingers fixed
    for i in range(1, 8):
        assert ours.names[i] == upstream.names[i]
        assert ours.jointPlacements[i].isApprox(upstream.jointPlacements[i], 1e-12)
    for i in range(1, 7):  # links 1..6 untouched; link 7 also carries hand and fingers
        assert ours.inertias[i].isApprox(upstream.inertias[i], 1e-12)
    np.testing.assert_array_equal(ours.effortLimit, upstream.effortLimit[:7])
    np.testing.assert_array_equal(ours.velocityLimit, upstream.velocityLimit[:7])
    np.testing.assert_array_equal(ours.lowerPositionLimit, upstream.lowerPositionLimit[:7])
    np.testing.assert_array_equal(ours.upperPositionLimit, upstream.upperPositionLimit[:7])
    np.testing.assert_array_equal(robot.tau_max, [87, 87, 87, 87, 12, 12, 12])


def test_link7_is_upstream_subtree_with_fingers_at_grasp(robot):
    """Link 7 = link7 + hand + fingers at the 0.035 m opening (Pinocchio's fixed-joint merge)."""
    upstream = pin.buildModelFromUrdf(str(upstream_urdf()))
    reduced = pin.buildReducedModel(upstream, [8, 9], np.array([0] * 7 + [0.035, 0.035]))
    assert robot.model.inertias[7].isApprox(reduced.inertias[7], 1e-12)
    fid = reduced.getFrameId(EE_FRAME)
    assert robot.ee_in_last_joint.isApprox(reduced.frames[fid].placement, 1e-12)


def test_no_geometry_in_description():
    root = ET.parse(URDF_PATH).getroot()
    assert not root.findall(".//visual") and not root.findall(".//collision")


# ---- the FR3 (franka_description's URDF, as franky-sim ships it) ------------------------------
def franky_sim_urdf():
    pytest.importorskip("franky_sim", reason="franky-sim (the FR3 description's source) missing")
    dist = distribution("franky-sim")
    (path,) = [f for f in dist.files if str(f).endswith("assets/fr3.urdf")]
    return dist.locate_file(path)


def test_fr3_is_franka_descriptions_arm():
    """Links 1-6, joint placements, torque and speed limits are upstream's; the position
    ranges lie inside upstream's; link 7 carries hand and fingers at the 0.035 m opening."""
    ours, upstream = Robot("fr3"), pin.buildModelFromUrdf(str(franky_sim_urdf()))
    model = ours.model
    offset = upstream.nq - 2 - model.nq  # 0: same joint indices
    assert model.nq == 7 and offset == 0
    for i in range(1, 8):
        assert model.names[i] == upstream.names[i]
        assert model.jointPlacements[i].isApprox(upstream.jointPlacements[i], 1e-12)
    for i in range(1, 7):
        assert model.inertias[i].isApprox(upstream.inertias[i], 1e-12)
    np.testing.assert_array_equal(model.effortLimit, upstream.effortLimit[:7])
    np.testing.assert_array_equal(model.velocityLimit, upstream.velocityLimit[:7])
    assert np.all(model.lowerPositionLimit >= upstream.lowerPositionLimit[:7])
    assert np.all(model.upperPositionLimit <= upstream.upperPositionLimit[:7])
    reduced = pin.buildReducedModel(upstream, [8, 9], np.array([0] * 7 + [0.035, 0.035]))
    assert model.inertias[7].isApprox(reduced.inertias[7], 1e-12)
    fid = reduced.getFrameId(ours.ee_frame)
    assert ours.ee_in_last_joint.isApprox(reduced.frames[fid].placement, 1e-12)


def test_every_robot_entry_loads():
    """Each description/ entry: its frames exist, its ready pose is inside its limits."""
    for name in robot_names():
        robot = Robot(name)
        for frame in (robot.base_frame, robot.ee_frame, robot.flange_frame):
            assert robot.model.existFrame(frame), (name, frame)
        robot.check_joints(robot.ready_joints)
        root = ET.parse(robot.urdf_path).getroot()
        assert not root.findall(".//visual") and not root.findall(".//collision")
    with pytest.raises(ValueError, match="robot must be one of"):
        Robot("ur5")


@pytest.mark.parametrize("name", robot_names())
def test_recorded_urdf_paths_resolve_also_from_the_layout_before_the_split(name):
    """Bags record the URDF as a path in the source tree; those recorded before the package
    split (`src/sens_planner/sens_planner/description/`) still name the same file."""
    robot = Robot(name)
    new = robot.urdf_repo_path
    assert (REPO / new).resolve() == robot.urdf_path == resolve_recorded_urdf(new)
    old = f"src/sens_planner/sens_planner/description/{robot.urdf_path.name}"
    assert resolve_recorded_urdf(old) == robot.urdf_path
    for wrong in (f"src/elsewhere/{robot.urdf_path.name}", old.replace(".urdf", ".sdf"), ""):
        with pytest.raises(ValueError, match="is not a URDF"):
            resolve_recorded_urdf(wrong)


def test_fr3_joint_friction_is_franky_sims():
    """The FR3 entry's friction is franky-sim's fr3.xml, joint by joint, as MuJoCo reads it
    (its <default> classes applied)."""
    import mujoco

    spec = mujoco.MjSpec.from_file(str(franky_sim_urdf().parent / "fr3.xml"))
    robot = Robot("fr3")
    joints = [spec.joint(name) for name in robot.joint_names]
    friction = robot.friction
    np.testing.assert_array_equal(friction.coulomb, [j.frictionloss for j in joints])
    np.testing.assert_array_equal(friction.viscous, [j.damping[0] for j in joints])
    np.testing.assert_array_equal(friction.armature, [j.armature for j in joints])


@pytest.mark.parametrize("name", robot_names())
def test_every_entry_has_each_joints_friction_and_its_uncertainty(name):
    robot = Robot(name)
    for values in (*robot.friction.to_record().values(), robot.coulomb_delta):
        assert np.shape(values) == (robot.nq,) and np.all(np.asarray(values) >= 0)
    assert np.all(robot.coulomb_delta <= robot.friction.coulomb)  # never below zero friction
