"""The contact-task environment every task of the suite derives from (SPEC section 3).

One `step` is one 30 Hz control period: the action (a target wrist pose for the impedance
controller) is checked, clipped to the task workspace, and held while physics runs at 480 Hz;
the wrist wrench is sampled at 120 Hz (four samples a step), tared and low-passed causally;
the three cameras render once. A task file supplies the scene, the controlled variation, the
perturbation, the per-tick task physics (erasing, peeling, ...) and the success rule.
`reset(options={"variation": {...}})` sets variation fields inside the task's `variation_ranges`;
`"out_of_distribution": True` widens them to its physical `variation_limits`, never further.

The robot is the suite version's (`SimConfig.suite_version`, `ROBOTS`): v1, the default, a Franka
FR3 arm holding the tool behind the wrist F/T sensor, its Cartesian impedance realised as joint
torques with joint friction and a payload the controller only knows as configured
(fawam.sim.fr3.FR3Arm); v0 the floating tool under an ideal impedance (fawam.sim.robot.FloatingTool),
kept to reproduce earlier results. Each episode also draws what a real cell varies and no camera
sees (the robot's and the task's `hidden_ranges`, none in v0: joint friction, payload, grip,
a board's or vase's spring mount, the cucumber's radius), recorded as `info["hidden"]`;
`options={"hidden": {...}}` sets fields inside those ranges.

Failure rules common to all tasks (a task adds its own, e.g. jammed or toppled):
  over_force    contact normal force above the task's limit at any wrench tick
  lost_contact  contact was made, then absent for `lost_contact_s` while the task is unfinished
  timeout       the time limit passed first
"""

from __future__ import annotations

import os
import string

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("LP_NUM_THREADS", "0")  # llvmpipe: no helper threads, measured fastest here

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from fawam.signal import Tare, WrenchFilter
from fawam.sim.config import SimConfig
from fawam.sim.fr3 import FR3Arm
from fawam.sim.inputs import check_variation, real_array
from fawam.sim.robot import FloatingTool, ToolSpec
from fawam.sim.scene import SpringMount, model_xml, mount_xml
from fawam.sim.sensors import WrenchSensor
from fawam.suite import (CONTACT_THRESHOLD_N, CONTROL_HZ, PHYSICS_HZ, STEPS_PER_WRENCH, WRENCH_HZ,
                         WRENCH_PER_CONTROL, rotation_matrix)

FAILURE_REASONS = ("jammed", "lost_contact", "over_force", "toppled", "timeout")
INSTRUCTION_CHARSET = string.ascii_letters + string.digits + " ,.;:'-()"
ROBOTS = {"v1": FR3Arm, "v0": FloatingTool}    # suite version -> the robot holding the tool


class ContactTaskEnv(gym.Env):
    """Base class: physics, sensing, cameras, action checking and common failure rules."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": CONTROL_HZ}

    # ---- what a task defines -------------------------------------------------------------
    task_name: str = ""
    instruction: str = ""
    variation_ranges: dict[str, tuple[float, float]] = {}
    variation_limits: dict[str, tuple[float, float]] = {}  # the widest the scene stays sound at
    perturbation_time_range_s: tuple[float, float] = (4.0, 8.0)
    perturbation_duration_s: float = 0.5
    max_force_n: float = 60.0
    # The contact force the task wants, the intervention operator's band ((0, inf): no contact
    # wanted), and the force its expert presses with, the operator's target; either may be a
    # property that follows the task (Pivot Box: 14 N, then 6 N, then none).
    force_band_n: tuple[float, float] = (0.0, np.inf)
    nominal_force_n: float = 0.0
    jam_force_n: float = np.inf      # the tool jams when its force on the task object stays above
    jam_time_s: float = 0.25         # this for this long (the task reports it via track_jam)
    # The contact's own stiffness, in series with the impedance (measured per task; inf: rigid).
    contact_stiffness_n_per_m: float = np.inf
    # What the task's cell varies and no camera sees, drawn per episode on suite v1 after the
    # robot's (docs/suite_v1.md); v0 varies none. A task naming `mounted_body` (one of its mocap
    # bodies) stands that body's geoms on a spring mount along the body's z on v1, its stiffness
    # the hidden `mount_stiffness_n_per_m` (fawam.sim.scene), mass `mount_mass_kg`.
    hidden_task_ranges: dict[str, tuple[float, float]] = {}
    mounted_body: str | None = None
    mount_mass_kg: float = 1.0
    run_on_s: float = 0.0            # how long a demonstration goes on after success (SimConfig.run_on)
    action_noise_scale: float = 1.0  # of the DART drift injected into demonstrations (fawam.sim.rollout)
    workspace_lo = np.array([-0.3, -0.3, 0.0, -0.6, -0.6, -0.6])
    workspace_hi = np.array([0.3, 0.3, 0.4, 0.6, 0.6, 0.6])
    home_pose = np.array([0.0, 0.0, 0.25, 0.0, 0.0, 0.0])
    scene_center = np.array([0.0, 0.0, 0.05])
    tool: ToolSpec
    def scene_xml(self) -> str:
        """Worldbody XML of the task's objects (static or mocap bodies)."""
        raise NotImplementedError

    def contact_xml(self) -> str:
        """Explicit <pair> elements between tool and task geoms (SPEC: explicit contact pairs)."""
        raise NotImplementedError

    def sample_perturbation(self, rng: np.random.Generator) -> dict[str, float]:
        return {}

    def reset_task(self, variation: dict[str, float]) -> None:
        raise NotImplementedError

    def apply_perturbation(self, frac: float) -> None:
        """Move the scene a fraction `frac` in [0, 1] of the way to the perturbed geometry."""

    def task_tick(self, contact_n: float) -> None:
        """Task physics at the wrench rate (erase cells, peel tiles, ...)."""

    def task_status(self) -> tuple[bool, str | None]:
        """(success, failure reason or None), checked every wrench tick."""
        raise NotImplementedError

    def progress(self) -> float:
        return 0.0

    def track_jam(self, object_force_n: float) -> None:
        """Feed the tool-object normal force of this wrench tick to the common jam rule."""
        self._jam_s = self._jam_s + 1.0 / WRENCH_HZ if object_force_n > self.jam_force_n else 0.0

    def geometry(self) -> dict:
        """Privileged geometry (true values) for the scripted experts and the operator."""
        raise NotImplementedError

    @property
    def press_stiffness_n_per_m(self) -> float:
        """Force per metre of pressing depth past first touch: the wrist impedance in series with
        the tool's pad (v1) and the contact. Experts (open-loop pressing depth, their force loop) and the simulated
        operator scale by it, so their force dynamics do not depend on the impedance setting."""
        return 1.0 / (1.0 / self.config.gains.kp_trans_n_per_m + 1.0 / self.robot.pad_stiffness_n_per_m
                      + 1.0 / self.contact_stiffness_n_per_m)

    def contact_gap(self) -> tuple[float, np.ndarray]:
        """(signed distance m of the tool from the true surface, the surface's outward unit normal):
        what the operator sees of a contact that is missed or too deep."""
        raise NotImplementedError

    def contact_place_error(self) -> tuple[float, np.ndarray | None]:
        """(error m, unit direction) from where on the surface the tool should push; (0, None), the
        default, for tasks where any place on the surface will do (all but Pivot Box)."""
        return 0.0, None

    # ---- construction ----------------------------------------------------------------------
    def __init__(self, config: SimConfig | None = None, render_mode: str | None = None, **overrides):
        config = config or SimConfig()
        if overrides:
            config = SimConfig.from_dict({**config.to_dict(), **overrides})
        config.validate()
        self.config = config
        self.render_mode = render_mode
        robot_xml = ROBOTS[config.suite_version].xml(self.tool, config.gains, self.workspace_lo, self.workspace_hi)
        self.model = mujoco.MjModel.from_xml_string(model_xml(self, robot_xml))
        self.data = mujoco.MjData(self.model)
        self.suite_version = config.suite_version
        self.robot = ROBOTS[self.suite_version](self.model, self.data, config.gains, self.home_pose)
        self.hidden_ranges = dict(self.robot.hidden_ranges)
        if self._cell_varies:
            self.hidden_ranges.update(self.hidden_task_ranges)
        self._mount = (SpringMount(self.model, self.mounted_body, self.mount_mass_kg)
                       if self._cell_varies and self.mounted_body else None)
        self._tool_geoms = np.array([mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, g)
                                     for g in self.tool.contact_geoms])
        if np.any(self._tool_geoms < 0):
            raise ValueError(f"{self.task_name}: tool contact geoms {self.tool.contact_geoms} not all in the model")
        self._is_tool_geom = np.zeros(self.model.ngeom, dtype=bool)    # geom id -> is it the tool's
        self._is_tool_geom[self._tool_geoms] = True
        self.hidden: dict[str, float] = {}
        self._renderer = None
        self._tick_contacts = None
        H, W = config.image_height, config.image_width
        obs = {
            "wrench": spaces.Box(-np.inf, np.inf, (config.wrench_history, 6), np.float32),
            "proprio": spaces.Box(-np.inf, np.inf, (12,), np.float32),
            "instruction": spaces.Text(max_length=256, min_length=1, charset=INSTRUCTION_CHARSET),
        }
        if config.render:
            obs["images"] = spaces.Dict({c: spaces.Box(0, 255, (H, W, 3), np.uint8) for c in config.cameras})
        self.observation_space = spaces.Dict(obs)
        self.action_space = spaces.Box(self.workspace_lo.astype(np.float32), self.workspace_hi.astype(np.float32),
                                       dtype=np.float32)
        self.variation: dict[str, float] = {}
        self.perturbation: dict[str, float] = {}
        self.t_s = 0.0
        self._needs_reset = True

    @property
    def _cell_varies(self) -> bool:
        """Whether this suite varies the task's cell (v1) or only its visible variation (v0)."""
        return self.config.suite_version != "v0"

    def mount_xml(self, closing: bool = False) -> str:
        """Inside the mocap body `mounted_body`, the opening (or the end) of its spring mount on v1;
        nothing on v0 (fawam.sim.scene)."""
        return mount_xml(self.mounted_body if self._cell_varies else None, self.mount_mass_kg, closing)

    def mount_deflection_m(self) -> float:
        """How far the spring mount has moved the mounted body along its z now (0 on v0)."""
        return 0.0 if self._mount is None else self._mount.deflection_m(self.data)

    # ---- helpers for tasks and experts -----------------------------------------------------
    @property
    def dt_s(self) -> float:
        return 1.0 / CONTROL_HZ

    def tool_pose(self) -> np.ndarray:
        """[x, y, z, rx, ry, rz] of the wrist (world frame, XYZ hinge angles)."""
        return self.robot.pose()

    def tool_velocity(self) -> np.ndarray:
        """[6] wrist velocity: linear (world, m/s) and the rates of the XYZ hinge angles (rad/s)."""
        return self.robot.velocity()

    def held_target(self) -> np.ndarray:
        """[6] the target wrist pose the impedance controller holds now."""
        return self.robot.held_target()

    def tool_rotation(self) -> np.ndarray:
        return rotation_matrix(self.tool_pose()[3:])

    def tool_point_world(self, p_tool: np.ndarray) -> np.ndarray:
        """A point of the tool, given in the wrist frame as the tool sits nominally, in world
        coordinates: where it truly is, with the tool's seat in the grip (v1) applied."""
        pose = self.tool_pose()
        offset = np.array([0.0, 0.0, self.robot.grip_offset_m])
        return pose[:3] + rotation_matrix(pose[3:]) @ (np.asarray(p_tool) - offset)

    def _gather_contacts(self) -> list[tuple[int, float, np.ndarray]]:
        """(other geom, normal force N, unit normal on the tool) for each tool contact now."""
        d, m = self.data, self.model
        out, f6 = [], np.zeros(6)
        if d.ncon == 0:
            return out
        geoms = d.contact.geom  # [ncon, 2]
        tool = self._is_tool_geom[geoms]                               # [ncon, 2]
        for i in np.flatnonzero(tool[:, 0] ^ tool[:, 1]):
            g1, g2 = geoms[i]
            in1 = bool(tool[i, 0])
            mujoco.mj_contactForce(m, d, int(i), f6)
            normal = d.contact.frame[i, :3]  # points from geom1 to geom2
            out.append((int(g2 if in1 else g1), float(f6[0]), (-1.0 if in1 else 1.0) * normal))
        return out

    def contact_force(self, other_geoms: np.ndarray | None = None) -> tuple[float, np.ndarray]:
        """Total normal force (N) on the tool's contact geoms, and its world-frame direction
        (pointing from the surface into the tool). Privileged: the truth, not the sensor.
        Within a wrench tick the contact list is gathered once and shared."""
        contacts = self._tick_contacts if self._tick_contacts is not None else self._gather_contacts()
        total, vec = 0.0, np.zeros(3)
        for other, fn, normal in contacts:
            if other_geoms is not None and other not in other_geoms:
                continue
            total += fn
            vec += fn * normal
        n = np.linalg.norm(vec)
        return total, (vec / n if n > 1e-9 else np.array([0.0, 0.0, 1.0]))

    def geom_id(self, name: str) -> int:
        i = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, name)
        if i < 0:
            raise KeyError(f"{self.task_name}: no geom named {name!r}")
        return i

    def body_id(self, name: str) -> int:
        i = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, name)
        if i < 0:
            raise KeyError(f"{self.task_name}: no body named {name!r}")
        return i

    # ---- gymnasium API ---------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._needs_reset = True
        rng = self.np_random
        variation = {k: float(rng.uniform(lo, hi)) for k, (lo, hi) in self.variation_ranges.items()}
        perturbation = self.sample_perturbation(rng)
        perturbation["t_s"] = float(rng.uniform(*self.perturbation_time_range_s))
        sensor_seed = int(rng.integers(2**31))
        variation.update(check_variation(self.task_name, options or {}, self.variation_ranges, self.variation_limits))
        hidden = self._draw_hidden(rng, (options or {}).get("hidden"))
        self.variation, self.perturbation = variation, perturbation
        self._perturb_frac = 0.0
        self._jam_s = 0.0

        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        self.robot.reset(self.home_pose, hidden)
        if self._mount is not None:
            self._mount.set_stiffness(hidden["mount_stiffness_n_per_m"])
        self.hidden = hidden
        self.reset_task(variation)
        mujoco.mj_forward(m, d)

        self.sensor = WrenchSensor(self.config.noise, WRENCH_HZ, np.random.default_rng(sensor_seed))
        self.tare = Tare()
        self.filter = WrenchFilter(cutoff_hz=self.config.filter_cutoff_hz, fs_hz=WRENCH_HZ)
        # Settle in free air, then tare over 0.1 s, as one does before a contact task.
        self.robot.physics(int(0.1 * PHYSICS_HZ))
        raw = []
        for _ in range(int(0.1 * WRENCH_HZ)):
            self.robot.physics(STEPS_PER_WRENCH)
            raw.append(self.sensor.read(self._physics_wrench()))
        self.tare.fit(np.array(raw))
        d.time = 0.0
        self.t_s = 0.0
        self._wrench_hist = np.zeros((self.config.wrench_history, 6))
        self._contact_made = False
        self._last_contact_t = 0.0
        self._max_contact_n = 0.0
        self._done_reason: str | None = None
        self._success = False
        self._success_t: float | None = None
        self._run_on_ended = False
        self._last = self._empty_tick_record()
        self._needs_reset = False
        return self.observation(), self._info(action_clipped=False)

    def _draw_hidden(self, rng: np.random.Generator, given: dict | None) -> dict[str, float]:
        """The hidden cell variation, the robot's then the task's, from its own stream after every
        other draw (so a v0 episode, with none, is bit for bit what it was), then the fields
        `options["hidden"]` sets."""
        if not self.hidden_ranges:
            if given:
                raise ValueError(f"{self.task_name}: options['hidden'] needs suite v1 (this env is {self.suite_version})")
            return {}
        hidden_rng = np.random.default_rng(int(rng.integers(2**31)))
        hidden = {k: float(hidden_rng.uniform(lo, hi)) for k, (lo, hi) in self.hidden_ranges.items()}
        hidden.update(check_variation(self.task_name, {"variation": given or {}}, self.hidden_ranges, {}))
        return hidden

    def _physics_wrench(self) -> np.ndarray:
        """Environment-on-tool wrench in the sensor (wrist) frame, from MuJoCo's sensors."""
        return -self.data.sensordata[:6].copy()

    def _empty_tick_record(self) -> dict:
        n = WRENCH_PER_CONTROL
        return {"wrench_t_s": np.zeros(n), "wrench_raw": np.zeros((n, 6)), "wrench_filtered": np.zeros((n, 6)),
                "contact_force_n": np.zeros(n)}

    def check_action(self, action) -> np.ndarray:
        """Raise a clear error for a malformed action; never touches the simulation."""
        a = real_array(action, "action")
        if a.shape != (6,):
            raise ValueError(f"action must have shape (6,) = target wrist pose [x, y, z, rx, ry, rz]; got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action has non-finite entries at {np.flatnonzero(~np.isfinite(a)).tolist()}: {a}")
        return a

    def clip_action(self, a: np.ndarray) -> tuple[np.ndarray, bool]:
        """The documented clipping rule: each component is clipped to the task's workspace box
        [workspace_lo, workspace_hi] (metres for x, y, z; radians for the hinge angles)."""
        c = np.clip(a, self.workspace_lo, self.workspace_hi)
        return c, bool(np.any(c != a))

    @property
    def episode_over(self) -> bool:
        if self._done_reason is not None:
            return True
        if not self._success:
            return False
        run_on_s = self.run_on_s if self.config.run_on else 0.0
        return self._run_on_ended or self.t_s - self._success_t >= run_on_s - 1e-9

    def _check_can_advance(self, call: str) -> None:
        if self._needs_reset:
            raise gym.error.ResetNeeded(f"{self.task_name}: {call}() before reset() (or after one that failed)")
        if self.episode_over:
            raise RuntimeError(f"{self.task_name}: {call}() after the episode ended; call reset()")

    def tick(self, action) -> dict:
        """Advance one wrench period (1/120 s) holding the target wrist pose `action`.

        The finest step of the suite, for a runtime that commands at the wrench rate (the
        corrector may run at up to 120 Hz). Same checking and clipping as `step`. Returns the
        tick record: t_s, wrench_raw [6], wrench_filtered [6], contact_force_n, action_clipped,
        and the episode status (success, failure_reason, terminated, truncated)."""
        self._check_can_advance("tick")
        a = self.check_action(action)
        target, clipped = self.clip_action(a)
        rec = self._advance(target)
        rec["action_clipped"] = clipped
        return rec

    def _advance(self, target: np.ndarray) -> dict:
        d = self.data
        self.robot.command(target)
        self.robot.physics(STEPS_PER_WRENCH)
        self.t_s = float(d.time)
        self._update_perturbation()
        raw = self.sensor.read(self._physics_wrench())
        filt = self.filter(self.tare(raw))
        self._tick_contacts = self._gather_contacts()
        contact_n, _ = self.contact_force()
        self._wrench_hist = np.roll(self._wrench_hist, -1, axis=0)
        self._wrench_hist[-1] = filt
        self.task_tick(contact_n)
        self._check_common(contact_n)
        if not self.episode_over and self._jam_s >= self.jam_time_s:
            self._done_reason = "jammed"
        if not self._success and not self.episode_over:
            self._success, self._done_reason = self.task_status()
            if self._success:
                self._success_t = self.t_s
        self._tick_contacts = None
        truncated = False
        if not self.episode_over and self.t_s >= self.config.time_limit_s - 1e-9:
            truncated = True
            self._done_reason = "timeout"
        if self._success and self._done_reason is not None:   # a rule fired during the run-on: it ends
            self._done_reason, self._run_on_ended, truncated = None, True, False
        terminated = self.episode_over and not truncated
        return {"t_s": self.t_s, "wrench_raw": raw, "wrench_filtered": filt, "contact_force_n": contact_n,
                "success": bool(self._success), "failure_reason": self._done_reason,
                "terminated": terminated, "truncated": truncated}

    def step(self, action):
        self._check_can_advance("step")
        a = self.check_action(action)
        target, clipped = self.clip_action(a)
        rec = self._empty_tick_record()
        terminated = truncated = False
        for k in range(WRENCH_PER_CONTROL):
            r = self._advance(target)
            rec["wrench_t_s"][k], rec["wrench_raw"][k], rec["wrench_filtered"][k] = r["t_s"], r["wrench_raw"], r["wrench_filtered"]
            rec["contact_force_n"][k] = r["contact_force_n"]
            terminated, truncated = r["terminated"], r["truncated"]
            if terminated or truncated:
                break
        self._last = rec
        return self.observation(), float(self._success), terminated, truncated, self._info(action_clipped=clipped)

    def _check_common(self, contact_n: float) -> None:
        self._max_contact_n = max(self._max_contact_n, contact_n)
        if contact_n > self.max_force_n:
            self._done_reason = "over_force"
            return
        if contact_n > CONTACT_THRESHOLD_N:
            self._contact_made = True
            self._last_contact_t = self.t_s
        elif self._contact_made and self.t_s - self._last_contact_t > self.config.lost_contact_s:
            self._done_reason = "lost_contact"

    def _update_perturbation(self) -> None:
        if not self.config.perturbation:
            return
        t0 = self.perturbation["t_s"]
        frac = float(np.clip((self.t_s - t0) / self.perturbation_duration_s, 0.0, 1.0))
        if frac > self._perturb_frac:
            self._perturb_frac = frac
            self.apply_perturbation(frac)

    def proprio(self) -> np.ndarray:
        return np.concatenate([self.tool_pose(), self.tool_velocity()]).astype(np.float32)

    def state_observation(self) -> dict:
        """The observation now without images: the filtered wrench window, proprio, instruction."""
        return {"wrench": self._wrench_hist.astype(np.float32), "proprio": self.proprio(),
                "instruction": self.instruction}

    def observation(self) -> dict:
        """The observation now (renders the cameras); `step` returns it, a runtime may call it."""
        obs = self.state_observation()
        if self.config.render:
            obs["images"] = self.render_cameras()
        return obs

    def render_cameras(self) -> dict[str, np.ndarray]:
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, self.config.image_height, self.config.image_width)
        out = {}
        for cam in self.config.cameras:
            self._renderer.update_scene(self.data, camera=cam)
            out[cam] = self._renderer.render()
        return out

    def render(self):
        if self.render_mode == "rgb_array":
            return np.concatenate(list(self.render_cameras().values()), axis=1)
        return None

    def _info(self, action_clipped: bool) -> dict:
        return {"t_s": self.t_s, "success": bool(self._success), "failure_reason": self._done_reason,
                "success_t_s": self._success_t,
                "progress": float(self.progress()), "action_clipped": action_clipped,
                "in_contact": bool(self._last["contact_force_n"][-1] > CONTACT_THRESHOLD_N),
                "max_contact_force_n": float(self._max_contact_n), "variation": dict(self.variation),
                "hidden": dict(self.hidden),
                "perturbation": dict(self.perturbation) if self.config.perturbation else None, **self._last}

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
