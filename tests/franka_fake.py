"""A stand-in for the franky module (the names FrankaRobot uses), with faults to inject, so the
Franka robot's fault paths run without franky-control or an arm (tests/test_franka_faults.py)."""

from __future__ import annotations

import types

import numpy as np


class ControlException(Exception):
    pass


class NetworkException(Exception):
    pass


class Affine:
    def __init__(self, matrix=None):
        self.matrix = np.eye(4) if matrix is None else np.array(matrix, dtype=np.float64)


class Duration:
    def __init__(self, s):
        self.s = s

    def to_sec(self):
        return self.s


def _home() -> np.ndarray:
    T = np.diag([1.0, -1.0, -1.0, 1.0])          # hand down, as franky-sim's FR3 starts
    T[:3, 3] = [0.5, 0.0, 0.5]
    return T


class State:
    def __init__(self, t, O_T_EE, wrench):
        self.time = Duration(t)
        self.O_T_EE = Affine(O_T_EE)
        self.F_T_EE = Affine(np.eye(4))
        self.EE_T_K = Affine(np.eye(4))
        self.K_F_ext_hat_K = np.array(wrench, dtype=np.float64)
        self.current_errors = "fake errors"


class Robot:
    """State time advances by 8 ms per read (a 1 kHz stream read at 120 Hz) unless `frozen`."""

    def __init__(self, host, **kw):
        self.host, self.kw = host, kw
        self.t, self.pose = 0.0, _home()
        self.wrench = np.zeros(6)
        self.in_control, self.frozen, self.has_errors = False, False, False
        self.pending: Exception | None = None      # raised by the next poll_motion
        self.targets: list[np.ndarray] = []
        self.recoveries = 0

    @property
    def state(self):
        if not self.frozen:
            self.t += 0.008
        return State(self.t, self.pose, self.wrench)

    @property
    def is_in_control(self):
        return self.in_control

    def poll_motion(self):
        if self.pending is not None:
            e, self.pending = self.pending, None
            self.in_control = False
            raise e
        return self.in_control

    def recover_from_errors(self):
        self.recoveries += 1
        self.has_errors = False
        return True


class CartesianImpedanceTracker:
    def __init__(self, robot, **gains):
        self.robot, self.gains = robot, gains
        robot.in_control = True
        self.stopped = False

    def set_target(self, affine):
        self.robot.targets.append(affine.matrix.copy())

    def stop(self):
        self.stopped = True
        self.robot.in_control = False


def fake_franky():
    """A fresh fake module; `.last` is the Robot made last."""
    mod = types.SimpleNamespace(ControlException=ControlException, NetworkException=NetworkException,
                                Affine=Affine, CartesianImpedanceTracker=CartesianImpedanceTracker,
                                RealtimeConfig=types.SimpleNamespace(Enforce="enforce", Ignore="ignore"), last=None)

    def make(host, **kw):
        mod.last = Robot(host, **kw)
        return mod.last

    mod.Robot = make
    return mod
