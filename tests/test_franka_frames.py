"""The Franka robot's frame conventions and configuration (fawam.robots.franka.frames, config),
no franky needed."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fawam.robots.franka.config import FrankaConfig
from fawam.robots.franka.frames import hinge_rates, invert, matrix_pose, pose_matrix, wrench_on_tool
from fawam.suite import rotation_matrix


def test_pose_matrix_round_trip_and_inverse():
    pose = np.array([0.4, -0.1, 0.3, 0.2, -0.3, 0.7])
    T = pose_matrix(pose)
    np.testing.assert_allclose(T[:3, :3], rotation_matrix(pose[3:]))
    np.testing.assert_allclose(matrix_pose(T), pose, atol=1e-12)
    np.testing.assert_allclose(invert(T) @ T, np.eye(4), atol=1e-12)
    with pytest.raises(ValueError, match="6 finite numbers"):
        pose_matrix([0.0, 0.0, np.nan, 0.0, 0.0, 0.0])


def test_libfranka_wrench_becomes_environment_on_tool_in_the_wrist_frame():
    # The robot pushes 5 N along K's +z: the environment pushes the tool 5 N along -z of K.
    k = np.array([0.0, 0.0, 5.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(wrench_on_tool(k, np.eye(4)), [0, 0, -5.0, 0, 0, 0])
    # K half a turn about x from the wrist and 0.1 m along the wrist's x: the force is +z in the
    # wrist frame and, applied 0.1 m along x, has the moment p x f = (0.1, 0, 0) x (0, 0, 5).
    S_T_K = pose_matrix([0.1, 0.0, 0.0, math.pi, 0.0, 0.0])
    np.testing.assert_allclose(wrench_on_tool(k, S_T_K), [0, 0, 5.0, 0, -0.5, 0], atol=1e-12)


def test_hinge_rates_match_the_derivative_of_the_angles():
    a0, da = np.array([0.3, -0.4, 0.9]), np.array([0.2, -0.5, 0.7])
    h = 1e-6
    R0, R1 = rotation_matrix(a0), rotation_matrix(a0 + h * da)
    W = (R1 - R0) / h @ R0.T                      # skew(omega), world frame
    omega = np.array([W[2, 1], W[0, 2], W[1, 0]])
    np.testing.assert_allclose(hinge_rates(a0, omega), da, atol=1e-5)


def test_config_defaults_are_the_simulator_impedance_and_bad_values_are_named():
    c = FrankaConfig()
    c.validate()
    assert (c.gains.kp_trans_n_per_m, c.gains.kp_rot_nm_per_rad) == (600.0, 30.0)
    with pytest.raises(ValueError, match="workspace_lo"):
        FrankaConfig(workspace_lo=(0.0,) * 5).validate()
    with pytest.raises(ValueError, match="not on axes \\[2\\]"):
        FrankaConfig(workspace_lo=(0, 0, 1, 0, 0, 0), workspace_hi=(1, 1, 0.5, 1, 1, 1)).validate()
    with pytest.raises(ValueError, match="realtime"):
        FrankaConfig(realtime="sometimes").validate()


def test_an_opencv_camera_without_opencv_says_what_to_install(monkeypatch):
    import sys

    from fawam.robots.franka.camera import OpenCVCamera

    monkeypatch.setitem(sys.modules, "cv2", None)                # as if OpenCV were not installed
    with pytest.raises(ImportError, match="opencv-python-headless"):
        OpenCVCamera("wrist", 0, (224, 224))
