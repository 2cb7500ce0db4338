"""The `fawam` command line: demo, collect, viz, tasks."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path


def _cmd_tasks(args) -> int:
    from fawam.sim import TASKS, env_class

    for name, (_, _, _, gym_id) in TASKS.items():
        cls = env_class(name)
        ranges = ", ".join(f"{k} [{lo:.3g}, {hi:.3g}]" for k, (lo, hi) in cls.variation_ranges.items())
        print(f"{name:17s} {gym_id:26s} \"{cls.instruction}\"  variation: {ranges}")
    return 0


def _cmd_demo(args) -> int:
    """Until the models exist: a scripted expert on one task, recorded, with video and plot."""
    from fawam.data.store import Recorder, write_episode
    from fawam.data.viz import plot_episode, render_episode_video
    from fawam.sim import make_env, make_expert
    from fawam.sim.rollout import run_expert_episode

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    env = make_env(args.task, render=True, perturbation=args.perturbation)
    expert = make_expert(args.task, env, mode=args.mode, seed=args.seed)
    recorder = Recorder(env, seed=args.seed, mode=args.mode)
    info = run_expert_episode(env, expert, seed=args.seed, on_step=recorder.on_step)
    episode_dir = write_episode(out / "episodes", recorder.episode(), overwrite=True)
    env.close()
    video = render_episode_video(episode_dir, out / f"{args.task}.mp4")
    plot = plot_episode(episode_dir, out / f"{args.task}_wrench.png")
    summary = {"task": args.task, "seed": args.seed, "mode": args.mode, "success": info["success"],
               "failure_reason": info["failure_reason"], "sim_time_s": round(info["t_s"], 3),
               "wall_time_s": round(time.perf_counter() - t0, 2), "episode": str(episode_dir),
               "video": str(video), "plot": str(plot)}
    print(json.dumps(summary, indent=2))
    return 0 if info["success"] or args.mode != "privileged" else 1


def _cmd_collect(args) -> int:
    if args.interventions:
        from fawam.collect.interventions import run_from_args
    else:
        from fawam.collect.demos import run_from_args
    return run_from_args(args)


def _cmd_train(args) -> int:
    if args.stage == "residual":
        from fawam.train.residual import run_from_args
    else:
        from fawam.train.cli_args import run_from_args
    return run_from_args(args)


def _cmd_viz(args) -> int:
    from fawam.data.viz import plot_episode, render_episode_video

    ep = Path(args.episode)
    out = Path(args.out) if args.out else ep
    out.mkdir(parents=True, exist_ok=True)
    print(render_episode_video(ep, out / "episode.mp4"))
    print(plot_episode(ep, out / "wrench.png"))
    return 0


def build_parser() -> argparse.ArgumentParser:
    from fawam.presets import PRESET_NAMES
    from fawam.sim import TASK_NAMES
    from fawam.sim.experts import EXPERT_MODES

    p = argparse.ArgumentParser(prog="fawam", description="Force-aware world action models: sim suite, data, models.")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("tasks", help="list the tasks of the suite")
    s.set_defaults(func=_cmd_tasks)

    s = sub.add_parser("demo", help="run the built-in simulated demo and write a video and a wrench plot")
    s.add_argument("--task", default="erase_whiteboard", choices=TASK_NAMES)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--mode", default="privileged", choices=EXPERT_MODES)
    s.add_argument("--perturbation", action="store_true", help="apply the task's mid-episode perturbation")
    s.add_argument("--out", default="outputs/demo")
    s.set_defaults(func=_cmd_demo)

    s = sub.add_parser("collect", help="collect scripted-expert demonstrations (or, with --interventions, "
                                       "policy rollouts corrected by the simulated operator) into an episode store")
    from fawam.collect.demos import add_arguments as add_collect_arguments
    from fawam.collect.interventions import add_arguments as add_intervention_arguments

    add_collect_arguments(s)
    add_intervention_arguments(s)
    s.set_defaults(func=_cmd_collect)

    s = sub.add_parser("train", help="train a stage of FAWAM: ae (0), video (1), action (2), residual (3); "
                                     "--evaluate for held-out metrics")
    from fawam.train.cli_args import add_arguments as add_train_arguments
    from fawam.train.config import STAGES
    from fawam.train.residual import add_arguments as add_residual_arguments

    add_train_arguments(s)
    add_residual_arguments(s)
    for action in s._actions:  # one --stage for both trainers
        if action.dest == "stage":
            action.choices = (*STAGES, "residual")
            action.help = "ae (stage 0), video (1), action (2), residual (3: the force-guided corrector)"
    s.set_defaults(func=_cmd_train)

    s = sub.add_parser("viz", help="video (three views + wrench trace) and wrench/contact plot of one episode")
    s.add_argument("episode", help="an episode directory of the store")
    s.add_argument("--out", help="output directory (default: the episode directory)")
    s.set_defaults(func=_cmd_viz)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, FileNotFoundError) as e:
        print(f"fawam {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
