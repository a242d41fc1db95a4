"""What RViz and Foxglove need to show a run: the robot's TF tree and the plan as markers.

`TfTree` turns joint positions into `tf2_msgs/TFMessage`s, one transform per URDF joint
(parent link -> child link), from Pinocchio's frame placements of the one URDF: the
revolute joints on /tf, the fixed ones on /tf_static. `plan_markers` draws the planned EE
path, the target and the predicted position tube (15) as `visualization_msgs/MarkerArray`
on `PLAN_MARKERS_TOPIC`, in the base frame: the tube's axis-aligned ellipsoids have the
diameters 2·`TUBE_MAGNIFICATION`·radius, because the true tubes are millimetres wide.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin
from geometry_msgs.msg import Point, TransformStamped
from std_msgs.msg import ColorRGBA
from tf2_msgs.msg import TFMessage
from visualization_msgs.msg import Marker, MarkerArray

from sens_core.robot import Robot

from .messages import set_stamp

TF_PERIOD_NS = 10_000_000  # /tf at 100 Hz, what RViz and Foxglove expect of a robot
PLAN_MARKERS_TOPIC = "/sens_planner/plan_markers"
TUBE_MAGNIFICATION = 50.0  # marker ellipsoid diameter = 2 x this x tube radius
TUBE_PERIOD_S = 0.1  # one tube ellipsoid per 0.1 s of the path, and one at t̄
PATH_WIDTH_M = 0.004
TARGET_DIAMETER_M = 0.015
# namespaces of plan_markers: the ellipsoid at t̄ is alone in its own
PATH_NS, TARGET_NS, TUBE_NS, TUBE_TBAR_NS = "path", "target", "tube", "tube_tbar"


class TfTree:
    """The joints of `robot.urdf_path` as TF edges (parent, child, fixed), transforms by FK."""

    def __init__(self, robot: Robot | None = None):
        self.robot = robot = Robot() if robot is None else robot
        joints = ET.parse(robot.urdf_path).getroot().findall("joint")
        self.edges = [
            (j.find("parent").get("link"), j.find("child").get("link"), j.get("type") == "fixed")
            for j in joints
        ]
        model = robot.model
        self._ids = {
            link: model.getFrameId(link, pin.FrameType.BODY)
            for edge in self.edges
            for link in edge[:2]
        }
        self._data = model.createData()

    def transforms(self, q, fixed: bool) -> list[tuple[str, str, pin.SE3]]:
        """(parent, child, child frame in the parent frame) of the fixed or the moving joints."""
        pin.framesForwardKinematics(self.robot.model, self._data, np.asarray(q, float))
        placements = self._data.oMf
        return [
            (parent, child, placements[self._ids[parent]].actInv(placements[self._ids[child]]))
            for parent, child, is_fixed in self.edges
            if is_fixed == fixed
        ]

    def message(self, q, stamp_ns: int, fixed: bool = False) -> TFMessage:
        """The TFMessage of the moving (or, `fixed`, the static) transforms at joints `q`."""
        msg = TFMessage()
        for parent, child, placement in self.transforms(q, fixed):
            tf = TransformStamped(child_frame_id=child)
            tf.header.frame_id = parent
            set_stamp(tf.header, stamp_ns)
            x, y, z = placement.translation.tolist()
            tf.transform.translation.x, tf.transform.translation.y = x, y
            tf.transform.translation.z = z
            quat = pin.Quaternion(placement.rotation)
            rotation = tf.transform.rotation
            rotation.x, rotation.y, rotation.z, rotation.w = quat.x, quat.y, quat.z, quat.w
            msg.transforms.append(tf)
        return msg


def _marker(ns: str, kind: int, rgba, base_frame: str, marker_id: int = 0) -> Marker:
    marker = Marker(ns=ns, id=marker_id, type=kind, action=Marker.ADD)
    marker.header.frame_id = base_frame  # stamp 0: the latest transform, also on replay
    marker.pose.orientation.w = 1.0
    marker.color = ColorRGBA(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])
    return marker


def _ellipsoid(ns: str, marker_id: int, center_m, radius_m, base_frame: str) -> Marker:
    marker = _marker(ns, Marker.SPHERE, (0.2, 0.5, 1.0, 0.35), base_frame, marker_id)
    marker.pose.position = Point(**dict(zip("xyz", map(float, center_m), strict=True)))
    sx, sy, sz = (2.0 * TUBE_MAGNIFICATION * np.asarray(radius_m, float)).tolist()
    marker.scale.x, marker.scale.y, marker.scale.z = sx, sy, sz
    return marker


def plan_markers(
    t_s, path_m, tube_radius_m, target_m, tbar_s: float, base_frame: str
) -> MarkerArray:
    """The nominal EE path (m, in the arm's `base_frame`, rows at times t_s), the target, and
    the position tube radii (m) along it, as markers; the tube ellipsoids magnified by
    TUBE_MAGNIFICATION."""
    t_s, path_m = np.asarray(t_s, float), np.asarray(path_m, float)[:, :3]
    radius = np.asarray(tube_radius_m, float)[:, :3]
    n = min(len(t_s), len(path_m), len(radius))
    path = _marker(PATH_NS, Marker.LINE_STRIP, (1.0, 0.6, 0.0, 1.0), base_frame)
    path.scale.x = PATH_WIDTH_M
    step = max(1, round(0.01 / (t_s[1] - t_s[0])))  # a point per 10 ms
    path.points = [Point(x=x, y=y, z=z) for x, y, z in path_m[:n:step].tolist()]
    target = _marker(TARGET_NS, Marker.SPHERE, (1.0, 0.1, 0.1, 1.0), base_frame)
    target.pose.position = Point(**dict(zip("xyz", map(float, target_m), strict=True)))
    target.scale.x = target.scale.y = target.scale.z = TARGET_DIAMETER_M
    every = max(1, round(TUBE_PERIOD_S / (t_s[1] - t_s[0])))
    tube = [
        _ellipsoid(TUBE_NS, i, path_m[k], radius[k], base_frame)
        for i, k in enumerate(range(0, n, every))
    ]
    k_bar = int(np.argmin(np.abs(t_s[:n] - tbar_s)))
    at_tbar = _ellipsoid(TUBE_TBAR_NS, 0, path_m[k_bar], radius[k_bar], base_frame)
    return MarkerArray(markers=[path, target, *tube, at_tbar])


def tube_markers_radius(marker: Marker) -> np.ndarray:
    """The tube radius (m, x y z) a tube ellipsoid marker stands for."""
    scale = np.array([marker.scale.x, marker.scale.y, marker.scale.z])
    return scale / (2.0 * TUBE_MAGNIFICATION)
