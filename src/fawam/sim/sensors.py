"""Simulated 6-axis wrist F/T sensor: what a real one adds on top of the physics.

MuJoCo's `force`/`torque` sensors give the interaction wrench between the tool and the wrist,
including the tool's weight. We flip the sign so the reading is the wrench the environment
applies to the tool (pressing down on a table reads +Fz in a tool frame whose z points up),
add white Gaussian noise and a bias that starts at a random offset and drifts as a random walk,
as strain-gauge sensors do with temperature.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class WrenchNoise:
    force_noise_n: float = 0.08            # white noise std per sample, N
    torque_noise_nm: float = 0.004         # white noise std per sample, Nm
    bias_init_n: float = 0.5               # initial force bias, uniform in +-, N
    bias_init_nm: float = 0.02             # initial torque bias, uniform in +-, Nm
    drift_n_per_sqrt_s: float = 0.02       # random-walk drift of the force bias
    drift_nm_per_sqrt_s: float = 0.001     # random-walk drift of the torque bias

    def validate(self) -> None:
        for name, v in self.__dict__.items():
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"WrenchNoise.{name} must be finite and >= 0, got {v}")


class WrenchSensor:
    """Turns the physics wrench into a raw sensor reading at the sensor rate."""

    def __init__(self, noise: WrenchNoise, rate_hz: float, rng: np.random.Generator):
        noise.validate()
        self.noise = noise
        self.dt_s = 1.0 / rate_hz
        self.rng = rng
        self.reset()

    def reset(self) -> None:
        n = self.noise
        lim = np.array([n.bias_init_n] * 3 + [n.bias_init_nm] * 3)
        self.bias = self.rng.uniform(-lim, lim)  # [6]

    def read(self, wrench_physics: np.ndarray) -> np.ndarray:
        """wrench_physics: [6] environment-on-tool wrench in the sensor frame (force N, torque Nm)."""
        n = self.noise
        drift = np.array([n.drift_n_per_sqrt_s] * 3 + [n.drift_nm_per_sqrt_s] * 3) * np.sqrt(self.dt_s)
        self.bias = self.bias + drift * self.rng.standard_normal(6)
        white = np.array([n.force_noise_n] * 3 + [n.torque_noise_nm] * 3) * self.rng.standard_normal(6)
        return wrench_physics + self.bias + white
