"""The one robot description: the Panda URDF shipped with this package, its limits and frames.

Planner (Pinocchio / CasADi) and simulator (MuJoCo) both load `URDF_PATH`; nothing else
describes the robot. Pictures (bags' /robot_description, rendered videos) add the meshes of
example-robot-data's Panda, the URDF ours derives from, link by link (`link_geometry`).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from functools import cached_property
from importlib.metadata import distribution
from pathlib import Path

import numpy as np
import pinocchio as pin

URDF_PATH = Path(__file__).resolve().parent / "description" / "panda.urdf"
URDF_REPO_PATH = "src/sens_planner/sens_planner/description/panda.urdf"

# Frame of the end-effector task point and of the payload parameters: between the fingers,
# 0.1034 m beyond the hand flange, axes of panda_hand (z out of the hand).
EE_FRAME = "panda_hand_tcp"
BASE_FRAME = "panda_link0"

# The Panda's "ready" pose (franka_ros), the default start configuration.
READY_JOINTS = np.array([0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4])

GRAVITY = np.array([0.0, 0.0, -9.81])

# The installed description package whose meshes the pictures use; its URDF names them by
# package://example-robot-data/robots/panda_description/meshes/{visual/*.dae,collision/*.stl}.
MESH_PACKAGE = "example-robot-data"
UPSTREAM_URDF = "robots/panda_description/urdf/panda.urdf"  # in its share folder

# Panda reach (m) of the EE frame from the shoulder (joint 2 axis), base frame.
REACH_M = 0.855
SHOULDER_M = np.array([0.0, 0.0, 0.333])


@dataclass(frozen=True)
class Robot:
    """Frozen robot description: the Pinocchio model and what the rest of the stack reads off it."""

    urdf_path: Path = URDF_PATH
    ee_frame: str = EE_FRAME

    @cached_property
    def model(self) -> pin.Model:
        model = pin.buildModelFromUrdf(str(self.urdf_path))
        model.gravity = pin.Motion(GRAVITY, np.zeros(3))
        return model

    @property
    def nq(self) -> int:
        return self.model.nq

    @cached_property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(self.model.names[1:])

    @property
    def q_min(self) -> np.ndarray:
        return self.model.lowerPositionLimit.copy()

    @property
    def q_max(self) -> np.ndarray:
        return self.model.upperPositionLimit.copy()

    @property
    def v_max(self) -> np.ndarray:
        return self.model.velocityLimit.copy()

    @property
    def tau_max(self) -> np.ndarray:
        """Symmetric torque limits, N·m: [87, 87, 87, 87, 12, 12, 12] for the Panda."""
        return self.model.effortLimit.copy()

    @cached_property
    def ee_frame_id(self) -> int:
        if not self.model.existFrame(self.ee_frame):
            raise ValueError(f"frame {self.ee_frame!r} is not in {self.urdf_path.name}")
        return self.model.getFrameId(self.ee_frame)

    @property
    def last_joint(self) -> int:
        """Index (Pinocchio) of the joint whose body carries the hand and the payload."""
        return self.model.frames[self.ee_frame_id].parentJoint

    @property
    def ee_in_last_joint(self) -> pin.SE3:
        """Placement of the EE / payload frame in the last joint's frame."""
        return self.model.frames[self.ee_frame_id].placement.copy()

    def model_with_payload(self, p: np.ndarray, placement: pin.SE3 | None = None) -> pin.Model:
        """Pinocchio model whose last joint body also carries payload p (Inertia arithmetic).

        `placement` is the payload frame in the EE frame (default: the EE frame itself).
        """
        from .payload import to_inertia  # payload sits downstream of the description

        placement = pin.SE3.Identity() if placement is None else placement
        model = self.model.copy()
        j = self.last_joint
        model.inertias[j] = model.inertias[j] + self.ee_in_last_joint.act(
            placement.act(to_inertia(p))
        )
        return model

    def check_joints(self, q: np.ndarray) -> np.ndarray:
        """Return q as a float array, or raise ValueError saying what is wrong with it."""
        q = np.asarray(q, dtype=float).reshape(-1)
        if q.shape != (self.nq,):
            raise ValueError(f"expected {self.nq} joint positions, got {q.size}")
        if not np.all(np.isfinite(q)):
            raise ValueError("joint positions must be finite")
        outside = np.flatnonzero((q < self.q_min) | (q > self.q_max))
        if outside.size:
            j = outside[0]
            raise ValueError(
                f"joint {j + 1} at {q[j]:.4f} rad is outside its limits "
                f"[{self.q_min[j]:.4f}, {self.q_max[j]:.4f}]"
            )
        return q


def mesh_package_share() -> Path:
    """share/example-robot-data of the installed distribution (where package:// resolves)."""
    dist = distribution(MESH_PACKAGE)
    (urdf,) = [f for f in dist.files if str(f).endswith(UPSTREAM_URDF)]
    return Path(dist.locate_file(urdf)).parents[UPSTREAM_URDF.count("/")]


def package_file(uri: str) -> Path:
    """The file a `package://example-robot-data/...` URI names."""
    prefix = f"package://{MESH_PACKAGE}/"
    if not uri.startswith(prefix):
        raise ValueError(f"{uri!r} is not a file of {prefix}")
    return mesh_package_share() / uri[len(prefix) :]


def link_geometry(kind: str = "visual") -> dict[str, list[ET.Element]]:
    """example-robot-data's <visual> or <collision> elements, by link name (meshes by URI)."""
    root = ET.parse(mesh_package_share() / UPSTREAM_URDF).getroot()
    return {link.get("name"): link.findall(kind) for link in root.iter("link")}


def description_with_meshes(urdf_path: Path = URDF_PATH) -> str:
    """The URDF text of `urdf_path` with upstream's visual meshes on its links (package:// URIs)."""
    root = ET.parse(urdf_path).getroot()
    geometry = link_geometry("visual")
    for link in root.iter("link"):
        link.extend(geometry.get(link.get("name"), []))
    return ET.tostring(root, encoding="unicode")
