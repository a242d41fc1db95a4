"""The shipped URDF is example-robot-data's Panda with fingers fixed and geometry removed."""

import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin

from sens_planner.robot import EE_FRAME, UPSTREAM_URDF, URDF_PATH, mesh_package_share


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
