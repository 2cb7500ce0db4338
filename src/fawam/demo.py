"""`fawam demo`: the main job on the built-in simulated default, end to end on a CPU.

1. A scripted expert does the task once, recorded into an episode store, with a video (three
   views, wrench trace) and a wrench/contact plot (about a minute).
2. Unless `--no-fawam`: FAWAM is trained inside the demo and closes the loop on the task:
   `demos` noisy-geometry force-feedback demonstrations are collected, stages 0-2 of the small
   model train on them on the `demo` preset's budget (fawam.presets: 150 / 300 / 600 of small's
   600 / 1800 / 9000 steps, about 7 minutes on 2 cores), and the trained policy drives `trials`
   held-out episodes (evaluation seeds 1,000,000..) through the runtime (`fawam eval`: 120 Hz
   wrench, 1 Hz chunks, the safety layer). The first one's video shows the three views, the
   measured force beside the decoder's predicted wrench, and the gate with its threshold.

Every step resumes: a rerun with the same `--out` skips the finished demonstrations, stages and
episode. The demo's policy sees one task on a fraction of the reproduction's budget; its outcome
is reported as it is.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

from fawam.presets import TRAIN_PRESETS, get_preset
from fawam.sim.experts import EXPERT_MODES
from fawam.suite import TASK_NAMES

DEMO_PRESET = "demo"          # fawam.presets: its model, windows and steps


@dataclass
class DemoCommand:
    task: str = field(default="erase_whiteboard", metadata={"help": "task of the suite", "choices": TASK_NAMES})
    seed: int = 0
    mode: str = field(default="privileged", metadata={"help": "scripted expert mode", "choices": EXPERT_MODES})
    perturbation: bool = field(default=False, metadata={"help": "apply the task's mid-episode perturbation"})
    out: str = field(default="outputs/demo", metadata={"help": "output directory"})
    fawam: bool = field(default=True, metadata={
        "help": "also train FAWAM on a cut-down budget and run it closed loop (--no-fawam: the expert only)"})
    demos: int = field(default=40, metadata={"help": "demonstrations collected for the demo's FAWAM"})
    trials: int = field(default=3, metadata={"help": "held-out episodes the demo's FAWAM runs (evaluation seeds)"})
    workers: int = field(default=2, metadata={"help": "collection and evaluation worker processes"})
    progress: bool = field(default=True, metadata={"help": "progress bars"})


def expert_episode(c: DemoCommand, out: Path) -> dict:
    """Part 1: one scripted expert episode, recorded, with its video and wrench plot."""
    from fawam.data.recorder import Recorder
    from fawam.data.store import write_episode
    from fawam.data.viz import plot_episode, render_episode_video
    from fawam.sim import make_env, make_expert
    from fawam.sim.rollout import run_expert_episode

    t0 = time.perf_counter()
    env = make_env(c.task, render=True, perturbation=c.perturbation)
    expert = make_expert(c.task, env, mode=c.mode, seed=c.seed)
    recorder = Recorder(env, seed=c.seed, mode=c.mode)
    info = run_expert_episode(env, expert, seed=c.seed, on_step=recorder.on_step)
    episode_dir = write_episode(out / "episodes", recorder.episode(), overwrite=True)
    env.close()
    video = render_episode_video(episode_dir, out / f"{c.task}.mp4")
    plot = plot_episode(episode_dir, out / f"{c.task}_wrench.png")
    return {"task": c.task, "seed": c.seed, "mode": c.mode, "success": info["success"],
            "failure_reason": info["failure_reason"], "sim_time_s": round(info["t_s"], 3),
            "wall_time_s": round(time.perf_counter() - t0, 2), "episode": str(episode_dir),
            "video": str(video), "plot": str(plot)}


def fawam_closed_loop(c: DemoCommand, out: Path) -> dict:
    """Part 2: collect, train stages 0-2 on the cut-down budget, run the policy closed loop."""
    from fawam.collect.demos import collect
    from fawam.eval.config import EvalCommand
    from fawam.eval.run import run_eval
    from fawam.train.command import TrainCommand, run

    timing = {}
    t0 = time.perf_counter()
    s = collect(c.task, c.demos, out / "demos", workers=c.workers, mode="noisy_force", progress=c.progress)
    if s["interrupted"] or not s["successes"]:
        raise RuntimeError(f"demo collection did not finish: {s}")
    timing["collect_s"] = round(time.perf_counter() - t0, 1)
    runs = out / "runs"
    for stage in ("ae", "video", "action"):
        t0 = time.perf_counter()
        cmd = TrainCommand(stage=stage, preset=DEMO_PRESET, data=str(out / "demos"), out=str(runs), tasks=(c.task,),
                           progress=c.progress)
        run(cmd, {})
        timing[f"train_{stage}_s"] = round(time.perf_counter() - t0, 1)
    t0 = time.perf_counter()
    ev = EvalCommand(policy=str(runs / "action" / "final"), tasks=(c.task,), trials=c.trials, videos=1,
                     workers=c.workers, out=str(out / "fawam_eval"), progress=False)
    info = run_eval(ev)
    timing["closed_loop_s"] = round(time.perf_counter() - t0, 1)
    videos = sorted(str(p) for p in (out / "fawam_eval").rglob("*.mp4"))
    return {"policy": ev.policy, "preset": DEMO_PRESET, "demonstrations": s["complete"],
            "steps": {st: get_preset(TRAIN_PRESETS, DEMO_PRESET).stage(st).steps for st in ("ae", "video", "action")},
            "successes": sum(e["success"] for e in info["episodes"]), "trials": len(info["episodes"]),
            "episodes": [{k: e[k] for k in ("seed", "success", "failure_reason")} for e in info["episodes"]],
            "eval_info": str(Path(ev.out) / "eval_info.json"), "video": videos[0] if videos else None,
            "wall_s": timing}


def run_demo(c: DemoCommand) -> int:
    out = Path(c.out)
    out.mkdir(parents=True, exist_ok=True)
    summary = {"expert": expert_episode(c, out)}
    print(json.dumps(summary["expert"], indent=2), flush=True)
    if c.fawam:
        summary["fawam"] = fawam_closed_loop(c, out)
        print(json.dumps(summary["fawam"], indent=2))
    (out / "demo_summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    ok = summary["expert"]["success"] or c.mode != "privileged"
    return 0 if ok else 1
