"""The two-finger gripper: asymmetric finger pads and the pinch motion.

Tool frame (see ``pinchbot.frames``): origin at the tool centre point (TCP) midway between the
fingertip pads, z along the approach axis (from the hand towards the tips, straight down at zero
rotation), y the closing axis. Finger 0 (convex) sits on the -y side, finger 1 (concave) on +y.

Each finger is a slab of ``thickness_m`` (along y) by ``width_m`` (along x) that runs from
``tip_m`` below the TCP up to ``body_m`` above it (the finger and the hand above it). Its inner face
is curved with sagitta ``curvature_m`` across the width: both fingers are bent towards +y (the
convex one bulges into the gap, the concave one recedes), so the gap between the faces is the
same ``d`` everywhere and the squeezed wall takes the pad's curvature. With the convex finger
inside the bowl the wall curves like the bowl; with the fingers swapped (Rz + 180 deg) it is bent
the wrong way.

The pinch follows the robot's sequence (docs/conventions.md [pinch]): move to the pose 5.5 cm back along the
approach axis with the gripper open at 4 cm, approach, close to ``d``, open, retract. Only the
approach and the closing move clay; opening and retracting leave it where it is.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pinchbot.config import check
from pinchbot.frames import tool_rotation


@dataclass
class GripperConfig:
    """Finger geometry [m] and the pinch sequence.

    thickness_m: finger slab thickness along the closing axis.
    width_m: finger width across the closing axis.
    tip_m: how far the fingertips reach below the TCP along the approach axis.
    body_m: how far the finger (and hand) extends above the TCP; clay there is pushed too.
    curvature_m: sagitta of the curved inner faces (concave / convex pads).
    open_m: gripper opening during approach and retreat (4 cm on the robot).
    approach_m: start of the approach, back along the approach axis (5.5 cm on the robot).
    """

    thickness_m: float = 0.008
    width_m: float = 0.030
    tip_m: float = 0.012
    body_m: float = 0.10
    curvature_m: float = 0.0015
    open_m: float = 0.04
    approach_m: float = 0.055

    def __post_init__(self):
        for name in ("thickness_m", "width_m", "tip_m", "body_m", "open_m", "approach_m"):
            check(getattr(self, name) > 0, f"gripper.{name} must be > 0, got {getattr(self, name)}")
        check(0 <= self.curvature_m < self.width_m / 2, "gripper.curvature_m must be in [0, width_m / 2)")

    def params(self) -> np.ndarray:
        """Geometry as a float64 vector for the compiled kernels."""
        return np.array(
            [self.thickness_m, self.width_m, self.tip_m, self.body_m, self.curvature_m], dtype=np.float64
        )


@dataclass
class ToolPose:
    """TCP position [m] and world-from-tool rotation for one physical action."""

    position_m: np.ndarray
    rotation: np.ndarray

    @classmethod
    def from_action(cls, action) -> ToolPose:
        a = np.asarray(action, dtype=np.float64)
        return cls(position_m=a[:3].copy(), rotation=tool_rotation(a[3], a[4], a[5]))

    @property
    def approach_axis(self) -> np.ndarray:
        return self.rotation[:, 2]

    @property
    def closing_axis(self) -> np.ndarray:
        return self.rotation[:, 1]
