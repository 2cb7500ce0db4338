"""One evaluation episode: a policy (+ corrector) through the runtime loop on a task, measured.

    runner = TaskRunner("peel_cucumber", cmd, render=False)   # env, robot, policy: once per task and worker
    record, drawing = runner.run(seed, draw=True)          # the record of eval_info.json (+ video inputs)

Every episode runs through `fawam.runtime.ControlLoop` exactly as in deployment: 120 Hz commands
through the default safety layer, the corrector at 10 Hz, one chunk per second, ideal or
latency-aware inference time; with `remote` the chunks come from a policy server
(fawam.runtime.remote.RemotePolicy) and all else runs here. The env renders at the checkpoint's image size (a scripted policy
reads no image: its env renders only for a video). Ground truth comes from the robot's status
(privileged contact force, success, failure reason, progress), read after every tick by a thin
wrapper around `SimRobot`, which also keeps the 30 Hz camera frames for a video; a wrapper around
the policy keeps its chunks (the predicted wrench the video draws).
"""

from __future__ import annotations

import time

import numpy as np

from fawam.suite import CONTACT_THRESHOLD_N


class MeasuredRobot:
    """A SimRobot that records the true contact force of every tick and, with `keep_frames`,
    every observation's camera images with their time."""

    def __init__(self, robot, keep_frames: bool = False):
        self.robot, self.keep_frames = robot, keep_frames
        self.realtime, self.wrench_hz = robot.realtime, robot.wrench_hz
        self.workspace_lo, self.workspace_hi = robot.workspace_lo, robot.workspace_hi
        self.contact_force_n: list[float] = []
        self.frames: list[tuple[float, dict]] = []

    def reset(self, seed=None, options=None):
        self.contact_force_n, self.frames = [], []
        return self.robot.reset(seed=seed, options=options)

    def advance(self) -> None:
        self.robot.advance()
        self.contact_force_n.append(self.robot.status()["contact_force_n"])

    def observe(self):
        obs = self.robot.observe()
        if self.keep_frames and "images" in obs:
            self.frames.append((self.robot.time_s(), {c: img.copy() for c, img in obs["images"].items()}))
        return obs

    def time_s(self) -> float:
        return self.robot.time_s()

    def read_wrench(self):
        return self.robot.read_wrench()

    def command(self, target_pose) -> None:
        self.robot.command(target_pose)

    def status(self):
        return self.robot.status()

    def close(self) -> None:
        self.robot.close()


class ChunkTape:
    """A chunk policy that keeps every chunk it returned: request n of a rollout is call n (the
    loop has one request in flight at a time), so chunk id n's predicted wrench is tape[n]."""

    def __init__(self, policy):
        self.policy = policy
        self.chunks: list[tuple[np.ndarray, np.ndarray | None]] = []

    def reset(self, seed: int | None = None) -> None:
        from fawam.runtime.policy import reset_policy

        self.chunks = []
        reset_policy(self.policy, seed)

    def predict_chunk(self, obs):
        actions, wrenches = self.policy.predict_chunk(obs)
        self.chunks.append((np.array(actions), None if wrenches is None else np.array(wrenches)))
        return actions, wrenches


def _stat(values, fn) -> float | None:
    return float(fn(values)) if len(values) else None


def episode_record(task: str, seed: int, summary: dict, robot: MeasuredRobot, variation: dict,
                   perturbation: dict | None, wall_s: float, hidden: dict | None = None) -> dict:
    """The per-episode fields of eval_info.json, from the loop's summary and the robot's truth."""
    status = summary["status"]
    force = np.asarray(robot.contact_force_n, dtype=np.float64)   # [ticks] true contact normal force
    touching = force[force > CONTACT_THRESHOLD_N]
    inf = summary["chunks"]["inference_s"]
    return {
        "task": task, "seed": int(seed), "variation": variation, "perturbation": perturbation,
        **({"hidden": hidden} if hidden else {}),
        "success": bool(status["success"]), "failure_reason": status.get("failure_reason"),
        "time_to_success_s": float(status["t_s"]) if status["success"] else None,
        "duration_s": float(status["t_s"]), "progress": float(status["progress"]),
        "peak_contact_force_n": float(status["max_contact_force_n"]),
        "mean_contact_force_n": _stat(touching, np.mean),           # over the ticks in contact
        "contact_fraction": _stat(force > CONTACT_THRESHOLD_N, np.mean),
        "safety_events": summary["safety"],                         # reason -> {onsets, ticks}
        "gate_activations": int(summary["corrector"]["gate_activations"]),
        "corrector_calls": int(summary["corrector"]["calls"]),
        "chunks": {k: summary["chunks"][k] for k in ("requested", "applied", "rejected", "deferred_requests")},
        "chunk_latency_s": {"median": inf["median"], "max": inf["max"]},   # wall time of inference
        "wall_s": round(float(wall_s), 3),
    }


def load_corrector(cmd):
    """The corrector checkpoint of `cmd` loaded (None without one)."""
    if not cmd.corrector:
        return None
    from fawam.policies.residual_corrector import LearnedCorrector

    return LearnedCorrector.from_pretrained(cmd.corrector)


class TaskRunner:
    """One task's env, robot, policy and corrector, built once and reused for its episodes; the
    policy source (fawam.eval.config.resolve_policy), the runtime config and the corrector are the
    evaluation's, given by its caller, else resolved here once."""

    def __init__(self, task: str, cmd, render: bool, source=None, runtime=None, corrector=None):
        from fawam.eval.config import resolve_policy, runtime_config
        from fawam.sim import make_env
        from fawam.sim.robot_io import SimRobot

        source = resolve_policy(cmd) if source is None else source
        size = source.image_size       # a scripted policy reads none; a server said what it reads
        kw = {} if size is None else {"image_width": size[0], "image_height": size[1]}
        if getattr(cmd, "suite_version", None):
            kw["suite_version"] = cmd.suite_version
        self.task, self.cmd = task, cmd
        self.env = make_env(task, render=render or size is not None, perturbation=cmd.perturbation, **kw)
        self.robot = MeasuredRobot(SimRobot(self.env))
        if source.kind == "remote":        # the server resets with our task and seed
            from fawam.runtime.remote import RemotePolicy

            self.policy = RemotePolicy(source.name, task=task)
        else:
            from fawam.policies.load import load_parsed_policy

            self.policy = load_parsed_policy(source.kind, source.name, self.env)
        self.corrector = corrector if corrector is not None else load_corrector(cmd)
        self.runtime = runtime if runtime is not None else runtime_config(cmd, source)

    def run(self, seed: int, draw: bool = False) -> tuple[dict, dict | None]:
        """Run the episode of `seed`; returns its record and, with `draw`, what its video needs:
        frames [(t_s, {camera: image})], the loop's trace, the chunks, the gate events and tau."""
        import dataclasses

        from fawam.runtime import ControlLoop, SafetyConfig

        self.robot.keep_frames = draw
        policy = ChunkTape(self.policy) if draw else self.policy
        t0 = time.perf_counter()
        with ControlLoop(self.robot, policy, self.corrector, dataclasses.replace(self.runtime, record_trace=draw),
                         SafetyConfig()) as loop:
            rollout = loop.run(seed=seed)
        env = self.env.unwrapped
        record = episode_record(self.task, seed, rollout.summary, self.robot, dict(env.variation),
                                dict(env.perturbation) if self.cmd.perturbation else None, time.perf_counter() - t0,
                                hidden=dict(env.hidden))
        if not draw:
            return record, None
        gates = [(e["t_sim_s"], e["gate"]) for e in rollout.events if e["event"] == "corrector"]
        drawing = {"frames": self.robot.frames, "trace": rollout.trace, "chunks": policy.chunks, "gates": gates,
                   "tau": float(self.runtime.tau)}
        return record, drawing

    def close(self) -> None:
        self.robot.close()
        if self.cmd.remote:
            self.policy.close()
