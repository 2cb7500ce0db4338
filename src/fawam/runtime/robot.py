"""The robot interface the runtime drives (SPEC 6). The simulator implements it
(`fawam.sim.robot_io.SimRobot`) without importing this module; a real arm (a Franka in
Cartesian impedance mode with a wrist F/T sensor) would implement it with wall-clock time.

Contract, per wrench period (1/`wrench_hz` s):

    robot.command(target)   # [6] target wrist pose [x, y, z, rx, ry, rz]: metres, XYZ hinge
                            # angles in radians, world frame; held by the impedance controller
    robot.advance()         # sim: run one wrench period; real: block until the next sensor sample
    robot.read_wrench()     # the newest sample: t_s, wrench_filtered [6], wrench_raw [6], proprio [12]

and `robot.observe()` (cameras + proprio + instruction) whenever the runtime wants a frame
(30 Hz). `time_s()` is the robot's clock: simulated seconds for the sim (`realtime = False`),
wall seconds on hardware (`realtime = True`). A sample whose `t_s` does not advance is stale.
The runtime validates everything it reads: a robot may hand it NaN, a wrong shape or a repeated
sample, and the safety layer turns that into a hold.

`WrenchSample` is the runtime's one sample type: what the safety layer keeps (float64 copies,
checked) and what the loop's sensing window and trace read. `read_wrench()` may return any object
with its four fields (the simulator's own `fawam.sim.robot_io.WrenchSample`, which mirrors it
field for field because the simulator may not import the runtime); the safety layer reads them by
name and copies them into a `WrenchSample`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class WrenchSample:
    """One sensor sample."""

    t_s: float                  # robot clock at the sample
    wrench_filtered: np.ndarray  # [6] tared, low-passed (10 Hz Butterworth), sensor frame, env on tool
    wrench_raw: np.ndarray       # [6] as read
    proprio: np.ndarray          # [12] wrist pose (world) + velocity at t_s


@runtime_checkable
class Robot(Protocol):
    realtime: bool               # True: time_s() is wall time and advance() blocks until the next period
    wrench_hz: float             # the sensor / command rate (120 Hz here)
    workspace_lo: np.ndarray     # [6] command bounds, the same units as the pose
    workspace_hi: np.ndarray     # [6]

    def reset(self, seed: int | None = None, options: dict | None = None) -> Mapping[str, Any]:
        """Start an episode at a safe pose; afterwards read_wrench() holds the first sample."""

    def time_s(self) -> float:
        ...

    def read_wrench(self) -> WrenchSample:
        """The newest sample: a WrenchSample or any object with its fields, read by name."""

    def observe(self) -> Mapping[str, Any]:
        """images {camera: [H, W, 3] uint8}, wrench [60, 6], proprio [12], instruction (str)."""

    def command(self, target_pose: np.ndarray) -> None:
        ...

    def advance(self) -> None:
        ...

    def status(self) -> Mapping[str, Any]:
        """At least {"done": bool, "success": bool, "failure_reason": str | None}; logged as is."""

    def close(self) -> None:
        ...
