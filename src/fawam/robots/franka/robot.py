"""A Franka FR3 / Panda behind the runtime's robot interface (fawam.runtime.robot.Robot).

    robot = FrankaRobot(FrankaConfig(host="172.16.0.2"))
    with ControlLoop(robot, policy, corrector) as loop:    # the unchanged runtime loop
        loop.run(duration_s=30.0, log_dir="runs/franka")
    robot.close()

franky-control runs libfranka's 1 kHz torque loop in C++: a client-side Cartesian impedance motion
(`franky.CartesianImpedanceTracker`, a `CartesianImpedanceTrackingMotion`) whose target this class
moves at the loop's 120 Hz. Each tick `command` sets the target wrist pose (converted to franky's
end effector frame: fawam.robots.franka.frames), `advance` sleeps to the next 1/120 s boundary on the
monotonic clock and reads the newest robot state and wrench reading, and `read_wrench` hands the
sample (tared and filtered: fawam.robots.franka.wrench) to the loop. Time is wall time
(`realtime = True`): the loop's chunk deadlines and staleness rules run on it.

`reset` connects on first use, refuses to start with clear errors (robot errors without
`auto_recover`, a wrist pose outside the task box), engages the impedance at the measured pose and
tares the wrench in free air. Faults (fawam.robots.franka.faults) stop new samples, so the safety
layer holds and logs, and `status()` reports them.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from collections.abc import Callable, Sequence

import numpy as np

from fawam.robots.franka.camera import CameraSource
from fawam.robots.franka.config import FrankaConfig
from fawam.robots.franka.faults import Fault, classify
from fawam.robots.franka.frames import invert, matrix_pose, pose_matrix
from fawam.robots.franka.wrench import LibfrankaWrench, WrenchConditioner, WrenchSource
from fawam.runtime.robot import WrenchSample
from fawam.suite import CONTROL_HZ

log = logging.getLogger("fawam.robots.franka")
AXES = ("x", "y", "z", "rx", "ry", "rz")
NO_RECOVERY = ("connection_lost", "state_stale")   # nothing to recover through a dead link


class WorkspaceError(ValueError):
    """The arm stands outside the task's workspace box: the robot will not start there."""


def import_franky():
    try:
        import franky
    except ImportError as e:
        raise ImportError("the Franka robot needs franky-control: pip install -e '.[franka]' "
                          f"(import franky failed: {e})") from e
    return franky


def outside_box(pose: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> list[str]:
    """'axis value < lo' / '> hi' for each axis of `pose` outside [lo, hi]."""
    out = []
    for i, name in enumerate(AXES):
        if pose[i] < lo[i]:
            out.append(f"{name} {pose[i]:.4g} < lo {lo[i]:.4g}")
        elif pose[i] > hi[i]:
            out.append(f"{name} {pose[i]:.4g} > hi {hi[i]:.4g}")
    return out


class FrankaRobot:
    realtime = True
    obs_hz = CONTROL_HZ

    def __init__(self, config: FrankaConfig | None = None, wrench_source: WrenchSource | None = None,
                 cameras: Sequence[CameraSource] = (), franky=None,
                 clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep):
        self.config = config = config or FrankaConfig()
        config.validate()
        self.wrench_hz = float(config.wrench_hz)
        self.period_s = 1.0 / self.wrench_hz
        self.workspace_lo = np.asarray(config.workspace_lo, dtype=np.float64)
        self.workspace_hi = np.asarray(config.workspace_hi, dtype=np.float64)
        self.wrench_source = wrench_source or LibfrankaWrench()
        self.cameras = list(cameras)
        self._franky, self._clock, self._sleep = franky, clock, sleep
        self._W_T_B = pose_matrix(config.base_to_world)
        self._B_T_W = invert(self._W_T_B)
        self._F_T_S = pose_matrix(config.flange_to_wrist)   # S: the wrist (sensor) frame
        self._S_T_F = invert(self._F_T_S)
        self._t0 = clock()
        self.arm = self.tracker = None
        self.fault: Fault | None = None
        self.conditioner = WrenchConditioner(self.wrench_hz)
        self.tick_wall_s: deque = deque(maxlen=1 << 16)     # monotonic time at each advance's return
        self.counts = {"ticks": 0, "overruns": 0, "workspace_clips": 0}
        self._sample = None
        self._target: np.ndarray | None = None
        self._next_tick: float | None = None

    # ---- connection ----------------------------------------------------------------------------
    @property
    def franky(self):
        if self._franky is None:
            self._franky = import_franky()
        return self._franky

    def connect(self) -> None:
        """Connect (once) and check the arm may start: no errors, the wrist inside the box."""
        if self.arm is not None:
            return
        fr, cfg = self.franky, self.config
        rt = fr.RealtimeConfig.Enforce if cfg.realtime == "enforce" else fr.RealtimeConfig.Ignore
        try:
            self.arm = fr.Robot(cfg.host, realtime_config=rt, default_torque_threshold=cfg.torque_threshold_nm,
                                default_force_threshold=cfg.force_threshold_n)
        except Exception as e:  # noqa: BLE001 - every connection failure is one clear error
            hint = " (no realtime kernel? FrankaConfig.realtime='ignore' only for a simulator)" \
                if "realtime" in str(e).lower() else ""
            raise ConnectionError(f"could not connect to the Franka at {cfg.host}: {type(e).__name__}: {e}{hint}") from e
        self._check_start()

    def _check_start(self) -> None:
        if self.arm.has_errors:
            if not self.config.auto_recover:
                raise RuntimeError(f"the Franka at {self.config.host} has errors ({self.arm.state.current_errors}); "
                                   "recover them (Desk, or FrankaConfig.auto_recover=True) before starting")
            if not self.arm.recover_from_errors():
                raise RuntimeError(f"the Franka at {self.config.host}: automatic error recovery failed")
        pose = self.wrist_pose(self.arm.state)
        bad = outside_box(pose, self.workspace_lo, self.workspace_hi)
        if bad:
            raise WorkspaceError(f"the wrist pose {np.round(pose, 4).tolist()} is outside the task workspace "
                                 f"({'; '.join(bad)}); move the arm into the box (guiding mode) or change "
                                 "FrankaConfig.workspace_lo / workspace_hi")

    # ---- frames ----------------------------------------------------------------------------------
    def wrist_pose(self, state) -> np.ndarray:
        """The wrist pose [6] (world) of a franky RobotState."""
        return matrix_pose(self._W_T_S(state))

    def _W_T_S(self, state) -> np.ndarray:
        return self._W_T_B @ state.O_T_EE.matrix @ invert(state.F_T_EE.matrix) @ self._F_T_S

    def _S_T_K(self, state) -> np.ndarray:
        return self._S_T_F @ state.F_T_EE.matrix @ state.EE_T_K.matrix

    def read_idle(self) -> tuple[np.ndarray, np.ndarray | None]:
        """(wrist pose [6], raw wrench [6] or None) read without starting any motion (a dry run)."""
        self.connect()
        state = self.arm.state
        got = self.wrench_source.read(state, self._S_T_K(state), self.time_s())
        pose, raw = self.wrist_pose(state), None if got is None else got[1]
        self._sample = WrenchSample(self.time_s(), np.zeros(6), np.zeros(6) if raw is None else raw,
                                    np.concatenate([pose, np.zeros(6)]))   # what observe() reads
        return pose, raw

    # ---- episode ---------------------------------------------------------------------------------
    def reset(self, seed: int | None = None, options: dict | None = None) -> dict:
        """Hold the measured pose under the impedance, tare the wrench; the first sample is the tared reading."""
        self.connect()
        self._stop_tracker()
        self.fault = None
        self._check_start()
        fr, g = self.franky, self.config.gains
        self.tracker = fr.CartesianImpedanceTracker(
            self.arm, translational_stiffness=g.kp_trans_n_per_m, rotational_stiffness=g.kp_rot_nm_per_rad,
            damping=[g.kv_trans_ns_per_m] * 3 + [g.kv_rot_nms_per_rad] * 3)
        self._t0, self._next_tick = self._clock(), None
        self._last_state_t, self._last_state_wall, self._last_reading_t = -np.inf, 0.0, -np.inf
        self._prev: tuple[float, np.ndarray] | None = None
        readings = []
        for _ in range(10 * self.config.tare_samples):        # at most 10x the tare time
            self._pace()
            got = self._read(self.time_s())
            if self.fault is not None:
                raise RuntimeError(f"the Franka faulted while taring: {self.fault.kind}: {self.fault.message}")
            if got is not None:
                readings.append(got[1])
            if len(readings) == self.config.tare_samples:
                break
        else:
            raise RuntimeError(f"wrench source {self.wrench_source.name!r} gave {len(readings)} of "
                               f"{self.config.tare_samples} readings while taring")
        self.conditioner.fit(np.array(readings))
        state = self._state
        self._F_T_EE = state.F_T_EE.matrix.copy()
        pose = self.wrist_pose(state)
        self._target = pose.copy()
        self._sample = WrenchSample(self.time_s(), np.zeros(6), readings[-1], np.concatenate([pose, np.zeros(6)]))
        return {"pose": pose, "tare_offset": self.conditioner.tare.offset.copy(), "wrench_source": self.wrench_source.name}

    def close(self) -> None:
        self._stop_tracker()
        self.wrench_source.close()
        for cam in self.cameras:
            cam.close()

    def _stop_tracker(self) -> None:
        if self.tracker is None:
            return
        tracker, self.tracker = self.tracker, None
        if self.fault is not None and self.fault.kind in NO_RECOVERY:
            return                        # the link is gone: nothing to stop, and franky would block on it
        try:
            tracker.stop()
        except Exception as e:  # noqa: BLE001 - stopping is best effort; the fault is already recorded
            log.warning("stopping the impedance motion: %s: %s", type(e).__name__, e)

    # ---- streams -----------------------------------------------------------------------------------
    def time_s(self) -> float:
        return self._clock() - self._t0

    def read_wrench(self) -> WrenchSample:
        return self._sample

    def observe(self) -> dict:
        images, stamps = {}, {}
        for cam in self.cameras:
            frame = cam.read()
            if frame is None:
                raise RuntimeError(f"camera {cam.name!r} gave no frame")
            images[cam.name], stamps[cam.name] = frame.image, frame.t_s
        obs = {"proprio": self._sample.proprio.astype(np.float32), "instruction": self.config.instruction,
               "wrench": np.zeros((60, 6), np.float32)}       # the loop puts its own 120 Hz window here
        if self.cameras:
            obs["images"], obs["image_t_s"] = images, stamps
        return obs

    # ---- commands -----------------------------------------------------------------------------------
    def command(self, target_pose: np.ndarray) -> None:
        """Move the impedance target to a wrist pose; a pose outside the box is clipped (and counted)."""
        a = np.asarray(target_pose, dtype=np.float64)
        if a.shape != (6,) or not np.all(np.isfinite(a)):
            raise ValueError(f"FrankaRobot.command needs a finite [6] target pose, got {a!r}")
        c = np.clip(a, self.workspace_lo, self.workspace_hi)
        if (c != a).any():
            self.counts["workspace_clips"] += 1
            log.warning("target outside the workspace clipped: %s", "; ".join(outside_box(a, self.workspace_lo,
                                                                                         self.workspace_hi)))
        self._target = c
        if self.fault is None and self.tracker is not None:
            T = self._B_T_W @ pose_matrix(c) @ self._S_T_F @ self._F_T_EE
            self.tracker.set_target(self.franky.Affine(T))

    def advance(self) -> None:
        """Sleep to the next tick, then take the newest state and wrench reading (none after a fault)."""
        self._pace()
        self.counts["ticks"] += 1
        now = self.time_s()
        got = self._read(now)
        if got is None:
            return
        t_s, raw = got
        pose = self.wrist_pose(self._state)
        vel = np.zeros(6)
        t_state = self._last_state_t
        if self._prev is not None and t_state > self._prev[0]:
            d = pose - self._prev[1]
            d[3:] = (d[3:] + np.pi) % (2 * np.pi) - np.pi
            vel = d / (t_state - self._prev[0])
        self._prev = (t_state, pose)
        self._sample = WrenchSample(t_s, self.conditioner(raw), raw, np.concatenate([pose, vel]))

    def _pace(self) -> None:
        now = self._clock()
        if self._next_tick is None:
            self._next_tick = now
        delay = self._next_tick - now
        if delay > 0:
            self._sleep(delay)
        elif -delay > self.period_s:          # a whole period late: count it, do not try to catch up
            self.counts["overruns"] += 1
            self._next_tick = now
        self._next_tick += self.period_s
        self.tick_wall_s.append(self._clock())

    def _read(self, now: float) -> tuple[float, np.ndarray] | None:
        """The newest new wrench reading (t_s, raw [6]), after checking the motion and the state stream."""
        if self.fault is not None:
            return None
        try:
            self.arm.poll_motion()                   # raises what ended the motion, if anything did
            running = self.arm.is_in_control
            state = self.arm.state if running else None
        except Exception as e:  # noqa: BLE001 - any franky exception is a fault, classified
            self._on_fault(classify(e, self.franky), f"{type(e).__name__}: {e}", now)
            return None
        if not running:
            self._on_fault("control_lost", "the impedance motion stopped without an exception", now)
            return None
        t_state = float(state.time.to_sec())
        if t_state > self._last_state_t:
            self._last_state_t, self._last_state_wall, self._state = t_state, now, state
        elif now - self._last_state_wall >= self.config.stale_state_s:
            self._on_fault("state_stale", f"no new robot state for {1e3 * (now - self._last_state_wall):.0f} ms "
                           f"(limit {1e3 * self.config.stale_state_s:.0f} ms)", now)
            return None
        else:
            return None
        got = self.wrench_source.read(self._state, self._S_T_K(self._state), now)
        if got is None or got[0] <= self._last_reading_t:
            return None
        self._last_reading_t = got[0]
        return got

    # ---- faults ------------------------------------------------------------------------------------
    def _on_fault(self, kind: str, message: str, now: float) -> None:
        self.fault = Fault(kind, message, now)
        log.error("Franka fault %s at %.3f s: %s", kind, now, message)
        if self.config.auto_recover:
            self.fault.recovery = self._recover(kind)

    def _recover(self, kind: str) -> str:
        if kind in NO_RECOVERY:
            return f"not tried: {kind} (no link to recover through)"
        try:
            if not self.arm.recover_from_errors():
                return "failed: recover_from_errors returned False"
            g = self.config.gains
            self.tracker = self.franky.CartesianImpedanceTracker(
                self.arm, translational_stiffness=g.kp_trans_n_per_m, rotational_stiffness=g.kp_rot_nm_per_rad,
                damping=[g.kv_trans_ns_per_m] * 3 + [g.kv_rot_nms_per_rad] * 3)
        except Exception as e:  # noqa: BLE001 - a failed recovery is reported, the arm stays stopped
            return f"failed: {type(e).__name__}: {e}"
        return "recovered: impedance re-engaged at the measured pose"

    def status(self) -> dict:
        f, now = self.fault, self.time_s()
        return {"done": f is not None and now - f.t_s >= self.config.fault_hold_s, "success": False,
                "failure_reason": None if f is None else f"robot_fault: {f.kind}",
                "fault": None if f is None else f.to_dict(), "t_s": now,
                "workspace_clips": self.counts["workspace_clips"], "overruns": self.counts["overruns"]}
