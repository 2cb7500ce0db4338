"""`fawam run --robot franka`: a policy (a checkpoint or a policy server) on a Franka through the
runtime (fawam.runtime.ControlLoop, the default safety layer), logged to events.jsonl + summary.json.

    fawam run --robot franka --host 172.16.0.2 --policy runs/ckpt [--corrector C] --dry-run
    fawam run --robot franka --host 172.16.0.2 --policy ws://gpu-box:8000 --task erase_whiteboard \\
        --camera wrist=0 --camera front=2 --duration-s 30

`--dry-run` connects, reads the state and the wrench, computes the first chunk from that
observation and prints it with the safety limits, without starting any motion.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from fawam.robots.franka.config import FrankaConfig


@dataclass
class RunCommand:
    robot: Literal["franka"] = field(default="franka", metadata={"help": "the robot (only franka for now)"})
    host: str = field(default="172.16.0.2", metadata={"help": "the robot's FCI address"})
    policy: str = field(default="", metadata={"help": "a checkpoint directory, or ws://host:port of a policy server"})
    corrector: str | None = field(default=None, metadata={"help": "a stage-3 corrector checkpoint"})
    task: str | None = field(default=None, metadata={
        "help": "the task: the policy gets the instruction it was trained on for it; a policy server resets "
                "with it"})
    camera: tuple[str, ...] | None = field(default=None, metadata={
        "help": "NAME=DEVICE: an OpenCV index, URL or file, or realsense:SERIAL (repeat: --camera wrist=0 "
                "--camera front=2)", "action": "append"})
    duration_s: float = field(default=30.0, metadata={"help": "rollout length in seconds"})
    log_dir: str = field(default="runs/franka", metadata={"help": "events.jsonl and summary.json go here"})
    realtime: Literal["enforce", "ignore"] = field(default="enforce", metadata={
        "help": "libfranka's realtime check; ignore only for a simulator"})
    auto_recover: bool = field(default=False, metadata={"help": "libfranka's automatic error recovery on a fault"})
    dry_run: bool = field(default=False, metadata={"help": "read state and wrench, print the first chunk; no motion"})

    def validate(self) -> None:
        if not self.policy:
            raise ValueError("fawam run needs --policy (a checkpoint directory or ws://host:port)")


def _policy(cmd: RunCommand):
    """(policy, image size (w, h) or None)."""
    if cmd.policy.startswith(("ws://", "wss://")):
        from fawam.runtime.remote import RemotePolicy

        policy = RemotePolicy(cmd.policy, task=cmd.task)
        size = policy.metadata.get("image_size")
        return policy, None if size is None else (int(size[0]), int(size[1]))
    from fawam.policies.load import load_policy, policy_image_size

    return load_policy(cmd.policy, None), policy_image_size(cmd.policy)


def _instruction(cmd: RunCommand, policy) -> str:
    """The instruction the policy was trained on for `--task` (a checkpoint's or a server's table)."""
    if cmd.task is None:
        return ""
    table = getattr(policy, "instructions", None)
    if table is None:
        table = getattr(policy, "metadata", {}).get("instructions") or {}
    if cmd.task not in table:
        raise ValueError(f"--task {cmd.task!r} is not one the policy was trained on: {sorted(table)}")
    return table[cmd.task]


def _cameras(cmd: RunCommand, size):
    from fawam.robots.franka.camera import open_camera

    cams = []
    for spec in cmd.camera or ():
        name, sep, dev = spec.partition("=")
        if not sep or not name:
            raise ValueError(f"--camera takes NAME=DEVICE (wrist=0), got {spec!r}")
        if size is None:
            raise ValueError("--camera given but the policy reads no images (its image size is unknown)")
        cams.append(open_camera(name, dev, size))
    return cams


def run(cmd: RunCommand) -> int:
    from fawam.robots.franka.robot import FrankaRobot
    from fawam.runtime import ControlLoop, RuntimeConfig, SafetyConfig

    cmd.validate()
    policy, size = _policy(cmd)
    robot = FrankaRobot(FrankaConfig(host=cmd.host, realtime=cmd.realtime, auto_recover=cmd.auto_recover,
                                     instruction=_instruction(cmd, policy)), cameras=_cameras(cmd, size))
    try:
        if cmd.dry_run:
            return _dry_run(robot, policy)
        corrector = None
        if cmd.corrector:
            from fawam.policies.residual_corrector import LearnedCorrector

            corrector = LearnedCorrector.from_pretrained(cmd.corrector)
        with ControlLoop(robot, policy, corrector, RuntimeConfig(), SafetyConfig()) as loop:
            out = loop.run(duration_s=cmd.duration_s, log_dir=cmd.log_dir, meta={"host": cmd.host, "policy": cmd.policy})
        print(json.dumps({k: out.summary[k] for k in ("ticks", "wall_time_s", "error", "status", "safety")},
                         indent=2, default=str))
        return 0 if out.summary["error"] is None and not out.summary["status"].get("fault") else 1
    finally:
        robot.close()


def _dry_run(robot, policy) -> int:
    import time

    from fawam.runtime.policy import run_chunk
    from fawam.runtime.safety import SafetyConfig, check_chunk

    pose, wrench = robot.read_idle()
    obs = robot.observe()
    res = run_chunk(policy, 0, obs, time.perf_counter())
    actions, _, problem = check_chunk(res.actions, res.wrenches) if res.error is None else (None, None, res.error)
    np.set_printoptions(precision=4, suppress=True, linewidth=140)
    print(f"wrist pose (world): {pose}\nraw wrench (env on tool, wrist frame, untared): {wrench}")
    print(f"workspace lo: {robot.workspace_lo}\nworkspace hi: {robot.workspace_hi}")
    print(f"safety: {json.dumps(SafetyConfig().to_dict())}")
    if actions is None:
        print(f"first chunk: rejected ({problem})")
        return 1
    out = (actions < robot.workspace_lo) | (actions > robot.workspace_hi)
    print(f"first chunk [{len(actions)}, 6] (inference {res.inference_s:.3f} s):\n{actions}")
    print(f"actions outside the workspace (would be clipped): {int(out.any(axis=1).sum())} of {len(actions)}")
    print(f"largest step from the measured pose: {np.abs(actions[:, :3] - pose[:3]).max():.4f} m")
    return 0
