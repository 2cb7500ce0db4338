"""The suite's fixed facts, defined once for every layer: task names, cameras, rates, the contact
threshold and the wrist pose convention (SPEC section 3).

The simulator builds on them; the data layer, the torch-free runtime and the command line read
them without importing MuJoCo. This module imports nothing of the project.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

# The paper's four tasks in a fixed order: a task id (the task embedding's index) means the same
# task in every run. `fawam.sim.TASKS` is keyed by these names.
TASK_NAMES = ("erase_whiteboard", "peel_cucumber", "pivot_box", "wipe_vase")
CAMERAS = ("wrist", "front", "top")
# v1: a Franka FR3 arm holds the tool (the default); v0: a floating tool under an ideal impedance.
SUITE_VERSIONS = ("v1", "v0")
DEFAULT_SUITE_VERSION = "v1"

# Physics rate chosen so that 120 Hz wrench samples and 30 Hz frames land on whole steps.
PHYSICS_HZ = 480.0
WRENCH_HZ = 120.0
CONTROL_HZ = 30.0                                   # frames, proprioception, one action per step
CHUNK_LEN = 30                                      # T: actions per chunk, 1 s at CONTROL_HZ (the paper's)
STEPS_PER_WRENCH = int(PHYSICS_HZ // WRENCH_HZ)     # 4
WRENCH_PER_CONTROL = int(WRENCH_HZ // CONTROL_HZ)   # 4

CONTACT_THRESHOLD_N = 0.5       # a normal force above this is contact ("in_contact", lost-contact rule)

# Wrist orientation: XYZ hinge angles (rx, ry, rz) with R = Rx(rx) Ry(ry) Rz(rz), i.e. scipy's
# intrinsic "XYZ" sequence: the hinge chain of the simulated robot and the robot interface's poses.
POSE_EULER = "XYZ"


_LAST_ROTATION: tuple = (None, None)     # (angles' bytes, matrix): the last call's, reused when asked again


def rotation_matrix(angles) -> np.ndarray:
    """[3, 3] rotation of the wrist for its hinge angles [rx, ry, rz].

    A tick asks for the same pose's rotation several times (the tool frame, its contact point,
    the sensor frame); the last answer is kept and a copy returned for the same angles, bit for
    bit what scipy computes (one reads a (key, value) pair atomically, so threads may share it)."""
    global _LAST_ROTATION
    a = np.asarray(angles, dtype=np.float64)
    key = (a.shape, a.tobytes())
    last_key, last = _LAST_ROTATION
    if key == last_key:
        return last.copy()
    R = Rotation.from_euler(POSE_EULER, a).as_matrix()
    _LAST_ROTATION = (key, R)
    return R.copy()


def rotation_angles(rotation: np.ndarray) -> np.ndarray:
    """Hinge angles [rx, ry, rz] of a rotation matrix (ry in [-pi/2, pi/2]): rotation_matrix's inverse."""
    return Rotation.from_matrix(rotation).as_euler(POSE_EULER)
