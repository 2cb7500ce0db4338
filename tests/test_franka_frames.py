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


class FakeRealSense:
    """pyrealsense2's pipeline / config / frame surface, one 480 x 640 colour frame per wait."""

    class stream:  # noqa: N801 - pyrealsense2's names
        color = "color"

    class format:  # noqa: N801
        rgb8 = "rgb8"

    def __init__(self, frames_ok=True):
        self.frames_ok, self.enabled, self.started, self.stopped = frames_ok, [], False, False
        fake = self

        class Config:
            def enable_device(self, serial):
                fake.enabled.append(("device", serial))

            def enable_stream(self, *args):
                fake.enabled.append(("stream", *args))

        class Color:
            def __bool__(self):
                return True

            def get_data(self):
                img = np.zeros((480, 640, 3), np.uint8)
                img[:, 320:] = 200                                      # right half bright
                return img

        class Frames:
            def get_color_frame(self):
                return Color()

        class Pipeline:
            def start(self, config):
                fake.started = True

            def try_wait_for_frames(self, timeout_ms):
                return fake.frames_ok, Frames()

            def stop(self):
                fake.stopped = True

        self.config, self.pipeline = Config, Pipeline


def test_a_realsense_camera_streams_rgb_resized_to_the_policy_and_stamped():
    from fawam.robots.franka.camera import RealSenseCamera

    rs = FakeRealSense()
    cam = RealSenseCamera("front", "123", (128, 96), clock=lambda: 4.5, rs=rs)
    frame = cam.read()
    assert frame.t_s == 4.5 and frame.image.shape == (96, 128, 3) and frame.image.dtype == np.uint8
    assert frame.image[:, :64].max() == 0 and frame.image[:, 64:].min() == 200      # left dark, right bright
    assert ("device", "123") in rs.enabled and ("stream", "color", 640, 480, "rgb8", 30) in rs.enabled
    cam.close()
    assert rs.started and rs.stopped
    rs.frames_ok = False
    assert RealSenseCamera("front", None, (128, 96), rs=rs).read() is None      # no frame in time: None


def test_a_realsense_camera_without_pyrealsense2_says_what_to_install(monkeypatch):
    import sys

    from fawam.robots.franka.camera import open_camera

    monkeypatch.setitem(sys.modules, "pyrealsense2", None)
    with pytest.raises(ImportError, match="pip install pyrealsense2"):
        open_camera("wrist", "realsense:", (128, 96))
