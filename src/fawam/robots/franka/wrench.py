"""Where the Franka robot's wrench comes from, and the conditioning every source goes through.

    source.read(state, wrist_T_k, now_s) -> (t_s, wrench [6]) or None   # newest raw reading, or none yet

A reading is raw: environment on tool, wrist (sensor) frame, tool weight and bias included. The
robot (fawam.robots.franka.robot) samples its source once per loop tick (120 Hz) and passes every
new reading through `WrenchConditioner`: `fawam.signal.Tare` fitted on free-air readings at reset,
then the 10 Hz Butterworth `fawam.signal.WrenchFilter`, as the simulator does (fawam.sim.env).

Two sources:
  * `LibfrankaWrench`: libfranka's estimated external wrench `K_F_ext_hat_K` of the newest 1 kHz
    robot state, converted by `frames.wrench_on_tool`; one reading per tick (the state's own time
    tells a new one), i.e. decimated to 120 Hz without an extra anti-alias stage (libfranka's
    estimate is itself low-passed).
  * `FTSensorWrench`: a wrist F/T sensor driver that pushes (t_s, wrench) readings into a queue
    (`push`, from its own thread) or is polled through a callable; the newest reading per tick is
    used, older ones in between are dropped (sample-and-hold at 120 Hz).
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable
from typing import Protocol, runtime_checkable

import numpy as np

from fawam.robots.franka.frames import wrench_on_tool
from fawam.signal import Tare, WrenchFilter


@runtime_checkable
class WrenchSource(Protocol):
    name: str

    def read(self, state, wrist_T_k: np.ndarray, now_s: float) -> tuple[float, np.ndarray] | None:
        """The newest raw reading (its time on the robot's clock, wrench [6]), or None."""

    def close(self) -> None:
        ...


class LibfrankaWrench:
    """The arm's own estimate (no sensor needed); its time is the time the state was read."""

    name = "libfranka"

    def read(self, state, wrist_T_k: np.ndarray, now_s: float) -> tuple[float, np.ndarray] | None:
        if state is None:
            return None
        return now_s, wrench_on_tool(state.K_F_ext_hat_K, wrist_T_k)

    def close(self) -> None:
        pass


class FTSensorWrench:
    """A wrist F/T sensor: readings pushed by its driver, or polled from `poll() -> (t_s, [6]) | None`.

    The driver's readings must already be environment on tool in the wrist frame (most sensors
    report the force the tool exerts on the sensor's mounting side: negate it in the driver), and
    time-stamped on the robot's clock (`FrankaRobot.time_s`).
    """

    name = "ft_sensor"

    def __init__(self, poll: Callable[[], tuple[float, np.ndarray] | None] | None = None, maxsize: int = 256):
        self._poll = poll
        self._queue: queue.Queue = queue.Queue(maxsize=maxsize)
        self._lock = threading.Lock()
        self._latest: tuple[float, np.ndarray] | None = None

    def push(self, t_s: float, wrench) -> None:
        """Called by the sensor driver for every reading (any thread); the oldest is dropped when full."""
        item = (float(t_s), np.asarray(wrench, dtype=np.float64).copy())
        with self._lock:
            if self._queue.full():
                self._queue.get_nowait()
            self._queue.put_nowait(item)

    def read(self, state, wrist_T_k: np.ndarray, now_s: float) -> tuple[float, np.ndarray] | None:
        if self._poll is not None:
            got = self._poll()
            if got is not None:
                self._latest = (float(got[0]), np.asarray(got[1], dtype=np.float64).copy())
        while True:
            try:
                self._latest = self._queue.get_nowait()
            except queue.Empty:
                break
        return self._latest

    def close(self) -> None:
        pass


class WrenchConditioner:
    """Tare (fitted on free-air readings) then the 10 Hz low-pass, on each new reading."""

    def __init__(self, fs_hz: float):
        self.tare = Tare()
        self.filter = WrenchFilter(fs_hz=fs_hz)

    def fit(self, readings: np.ndarray) -> None:
        self.tare.fit(readings)
        self.filter.reset()

    def __call__(self, raw: np.ndarray) -> np.ndarray:
        return self.filter(self.tare(raw))
