"""The Franka robot's configuration: where the arm stands, where the sensor sits, the box it may
move in, the impedance it holds, and what it does on a fault (fawam.robots.franka.robot)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Literal

import numpy as np

# The simulated FR3's wrist on its flange (suite v1: the tool along the wrist's -z, fawam.suite)
# and its wrist impedance are the defaults here, so simulation and robot share one convention.
from fawam.sim.fr3 import FLANGE_TO_WRIST
from fawam.sim.robot import ImpedanceGains
from fawam.suite import WRENCH_HZ


@dataclass(frozen=True)
class FrankaConfig:
    host: str = "172.16.0.2"                     # the robot's FCI address
    base_to_world: tuple = (0.0,) * 6            # world_T_base as a pose [x, y, z, rx, ry, rz]
    flange_to_wrist: tuple = FLANGE_TO_WRIST     # flange_T_wrist: the F/T sensor (wrist) frame on the flange
    # The task's box for wrist poses (world frame). The default is a cautious region in front of an
    # arm standing at the world origin, hand down (wrist angles near (0, 0, -pi/4) there).
    workspace_lo: tuple = (0.30, -0.25, 0.10, -0.6, -0.6, -math.pi)
    workspace_hi: tuple = (0.70, 0.25, 0.75, 0.6, 0.6, math.pi)
    gains: ImpedanceGains = field(default_factory=ImpedanceGains)
    wrench_hz: float = WRENCH_HZ                 # the loop's rate: commands and wrench samples
    tare_samples: int = 60                       # free-air samples averaged at reset (0.5 s)
    stale_state_s: float = 0.05                  # no new robot state this long -> fault "state_stale"
    fault_hold_s: float = 0.15                   # after a fault, status() says done this much later
    auto_recover: bool = False                   # on a fault: libfranka's automatic error recovery
    realtime: Literal["enforce", "ignore"] = "enforce"   # "ignore" only for a simulator or a test bench
    torque_threshold_nm: float = 20.0            # libfranka collision reflex thresholds (franky defaults)
    force_threshold_n: float = 30.0
    instruction: str = ""                        # handed to the policy with every observation

    def validate(self) -> None:
        for name in ("base_to_world", "flange_to_wrist", "workspace_lo", "workspace_hi"):
            v = np.asarray(getattr(self, name), dtype=np.float64)
            if v.shape != (6,) or not np.all(np.isfinite(v)):
                raise ValueError(f"FrankaConfig.{name} must be 6 finite numbers, got {getattr(self, name)!r}")
        lo, hi = np.asarray(self.workspace_lo), np.asarray(self.workspace_hi)
        if np.any(lo >= hi):
            axes = [i for i in range(6) if lo[i] >= hi[i]]
            raise ValueError(f"FrankaConfig workspace: lo must be below hi on every axis; not on axes {axes}")
        self.gains.validate()
        for name in ("wrench_hz", "stale_state_s", "fault_hold_s", "torque_threshold_nm", "force_threshold_n"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"FrankaConfig.{name} must be a positive number, got {v!r}")
        if not isinstance(self.tare_samples, int) or self.tare_samples < 1:
            raise ValueError(f"FrankaConfig.tare_samples must be an int >= 1, got {self.tare_samples!r}")
        if self.realtime not in ("enforce", "ignore"):
            raise ValueError(f"FrankaConfig.realtime must be 'enforce' or 'ignore', got {self.realtime!r}")

    def to_dict(self) -> dict:
        return asdict(self)
