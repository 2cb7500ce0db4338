"""A scripted chunk policy: a task's scripted expert run open loop, one chunk per call.

It stands in for the world action model where one is not trained yet (tests, the intervention
operator's first data): the same interface as FawamPolicy,

    policy = ScriptedChunkPolicy(env, mode="noisy", seed=expert_seed(seed))
    policy.reset()                          # after env.reset: the expert draws its geometry estimate
    actions, wrenches = policy.predict_chunk(obs)   # [T, 6] absolute target poses, [T, 6] predicted wrench

A chunk is planned from one observation: the expert's first action of the chunk sees the real
observation, the next T - 1 see the plan's own prediction of it (the tool where the previous
target put it, the wrench the plan expects), the way a chunk policy executes open loop for the
chunk's horizon. In `noisy` mode (the default) the expert plans from a camera-grade geometry
estimate (about 5 mm, 3 degrees off) and presses the open-loop depth F_des / K, so contact is
often abnormal (too light, lost, too hard, jammed): what the intervention operator must fix.

Modes are the experts' (fawam.sim.experts.EXPERT_MODES) and `anchored`: the `blind` expert (true
geometry, no force reading) that once per chunk re-anchors its press on the measured wrist pose:
every contact action of the chunk is shifted along the surface normal so that the first one is the
measured pose plus the nominal in-contact delta F_des / K (K the wrist impedance). That is the best
a vision + proprio delta policy can represent; under an ideal impedance (suite v0) it presses with
exactly F_des, so it measures whether a suite needs force sensing at all.

The predicted wrench is the force the plan expects: the expert's force target along its
*estimated* surface normal, scaled by how far its planned press depth has got, rotated into the
sensor frame of the planned pose (environment on tool, tared and filtered as obs["wrench"]);
torques are predicted as zero. The chunk policy needs the simulator (it reads the expert's plan),
so it lives beside the learned policies only for the interface; nothing in the sim imports it.
"""

from __future__ import annotations

import numpy as np

from fawam.sim.experts import EXPERT_MODES
from fawam.suite import CHUNK_LEN, rotation_matrix

SCRIPTED_PREFIX = "scripted"
ANCHORED = "anchored"
SCRIPTED_MODES = (*EXPERT_MODES, ANCHORED)
SMOOTH_SAMPLES = 30    # 0.25 s at 120 Hz


class _PlannedTool:
    """The environment as the expert sees it while a chunk is planned: everything is the real
    env's except the tool's state, which is the plan's (the pose the previous target put it at)."""

    def __init__(self, env):
        self._env = env
        self.pose = np.zeros(6)
        self.velocity = np.zeros(6)

    @property
    def unwrapped(self):
        return self

    def __getattr__(self, name):
        return getattr(self._env, name)

    def tool_pose(self) -> np.ndarray:
        return self.pose.copy()

    def tool_velocity(self) -> np.ndarray:
        return self.velocity.copy()

    def tool_rotation(self) -> np.ndarray:
        return rotation_matrix(self.pose[3:])

    def tool_point_world(self, p_tool) -> np.ndarray:
        return self.pose[:3] + rotation_matrix(self.pose[3:]) @ np.asarray(p_tool, dtype=np.float64)


class ScriptedChunkPolicy:
    """A task's scripted expert (fawam.sim.experts) as an open-loop chunk policy."""

    def __init__(self, env, mode: str = "noisy", seed: int | None = None, chunk_len: int = CHUNK_LEN):
        from fawam.sim import make_expert

        if chunk_len < 1:
            raise ValueError(f"chunk_len must be >= 1, got {chunk_len}")
        self.env = env.unwrapped
        self.mode, self.seed, self.chunk_len = mode, seed, int(chunk_len)
        self._expert_mode = "blind" if mode == ANCHORED else mode
        self._tool = _PlannedTool(self.env)
        self.expert = make_expert(self.env.task_name, self._tool, mode=self._expert_mode, seed=seed)
        self._started = False

    @property
    def spec(self) -> str:
        return f"{SCRIPTED_PREFIX}:{self.mode}"

    def reset(self, seed: int | None = None) -> None:
        """Start an episode; call after env.reset (the expert reads the new geometry)."""
        if seed is not None:
            from fawam.sim import make_expert

            self.seed = seed
            self.expert = make_expert(self.env.task_name, self._tool, mode=self._expert_mode, seed=seed)
        self._started = False

    def predict_chunk(self, obs: dict) -> tuple[np.ndarray, np.ndarray]:
        proprio = np.asarray(obs["proprio"], dtype=np.float64)
        wrench = np.asarray(obs["wrench"], dtype=np.float64)
        if proprio.shape != (12,) or wrench.ndim != 2 or wrench.shape[1] != 6:
            raise ValueError(f"obs needs proprio [12] and wrench [N, 6]; got {proprio.shape}, {wrench.shape}")
        tool = self._tool
        tool.pose, tool.velocity = proprio[:6].copy(), proprio[6:].copy()
        if not self._started:
            self.expert.reset(obs, {})
            self._started = True
        T, dt = self.chunk_len, self.env.dt_s
        actions, wrenches = np.zeros((T, 6)), np.zeros((T, 6))   # [T, 6] each
        # The plan reads the force averaged over the window's last quarter second, not its last
        # sample: its whole next second follows from this one reading, and an arm's stick-slip
        # (suite v1) swings the last sample by newtons.
        window = wrench.astype(np.float32).copy()
        window[-1] = wrench[-SMOOTH_SAMPLES:].mean(axis=0)
        o = {"proprio": proprio.astype(np.float32), "wrench": window, "instruction": obs.get("instruction", "")}
        forces = np.zeros((T, 3))                                 # [T, 3] planned force, world
        for k in range(T):
            a = np.asarray(self.expert.act(o), dtype=np.float64)
            actions[k] = a
            forces[k] = self.expert.planned_force_world()
            R = rotation_matrix(a[3:])
            wrenches[k, :3] = R.T @ forces[k]   # sensor frame of the planned pose
            # The plan's next observation: the tool at this target, the expected wrench.
            tool.velocity = np.concatenate([(a[:3] - tool.pose[:3]) / dt, (a[3:] - tool.pose[3:]) / dt])
            tool.pose = a.copy()
            hist = np.roll(o["wrench"], -1, axis=0)
            hist[-1] = wrenches[k]
            o = {"proprio": np.concatenate([tool.pose, tool.velocity]).astype(np.float32),
                 "wrench": hist.astype(np.float32), "instruction": o["instruction"]}
        if self.mode == ANCHORED:
            self._anchor(actions, forces, proprio[:3])
        return actions, wrenches

    def _anchor(self, actions: np.ndarray, forces: np.ndarray, wrist_m: np.ndarray) -> None:
        """Shift the chunk's contact actions along the first contact action's surface normal so
        that it presses F_des / K past the measured wrist position (in place)."""
        contact = np.linalg.norm(forces, axis=1) > 1e-6
        if not contact.any():
            return
        k = int(np.argmax(contact))
        f = forces[k]
        force_des_n = float(np.linalg.norm(forces[contact], axis=1).max())
        normal = f / np.linalg.norm(f)                    # out of the surface, into the tool
        delta_m = force_des_n / self.env.config.gains.kp_trans_n_per_m
        shift = (wrist_m @ normal - delta_m) - actions[k, :3] @ normal
        actions[contact, :3] += shift * normal

