"""The GPU user's path, once: one optimiser step of every stage at the `paper` preset's widths (the
autoencoder, the video world model, the FAWAM decoder, the three VLA baselines and the corrector),
then one chunk of the trained-for-a-step policy through the runtime, on a few short episodes at
the paper's resolution. Per stage: the build time (stage 0's includes encoding every frame of the
episodes into the latent cache), the step time, the parameters trained and the peak memory (the
GPU's where one is used, else the process's resident set).

    python benchmarks/paper_one_step.py --out /tmp/paper_one_step                  # CPU: batch 2
    python benchmarks/paper_one_step.py --out /tmp/paper_one_step --batch-size 64  # a GPU: the paper's

The demonstrations are `--episodes` of one task collected at the paper's image size (seeds
0.., the last one held out when there are 10); every stage trains on one episode per split
(--max-episodes-per-task 1). The corrector's intervention episode is the recovering operator on
the scripted privileged expert (the corrector's networks do not depend on the preset; its force
encoder is the paper decoder's). A GPU runs the stages in bf16 (the paper preset's), a CPU in
float32. Prints a table and writes <out>/paper_one_step.json.
"""

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

import torch

STAGES = (("ae", "none"), ("video", "none"), ("action", "none"), ("vla", "none"), ("vla", "forcevla"),
          ("vla", "tavla"))


def peak_memory_gib() -> float:
    if torch.cuda.is_available():
        return torch.cuda.max_memory_allocated() / 2**30
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20      # kB on Linux


def reset_peak() -> None:
    if torch.cuda.is_available():
        torch.cuda.reset_peak_memory_stats()


def collect(out: Path, task: str, episodes: int) -> Path:
    root = out / "demos"
    subprocess.run([sys.executable, "-m", "fawam", "collect", "--preset", "paper", "--task", task, "--episodes",
                    str(episodes), "--root", str(root), "--mode", "noisy_force", "--no-progress"], check=True)
    return root


def one_step(stage: str, force: str, data: Path, out: Path, task: str, batch: int, extra=None) -> dict:
    from fawam.train.stages import RunOptions, build_stage
    from fawam.train.trainer import run_stage

    overrides = dict(extra or {}) if stage == "residual" else {
        "steps": 1, "log_every": 1, "ckpt_every": 1, "eval_every": 0, "batch_size": batch, "warmup_steps": 0,
        "eval_samples": 2, "mixed_precision": "bf16" if torch.cuda.is_available() else "no"}
    opts = RunOptions(stage=stage, preset="paper", data=str(data), out=str(out / "runs"), tasks=(task,),
                      vla_force=force, max_episodes_per_task=1,
                      **({"intervention_data": (str(out / "interventions"),),
                          "force_encoder": str(out / "runs" / "action" / "final")} if stage == "residual" else {}),
                      overrides=overrides)
    reset_peak()
    t0 = time.perf_counter()
    built = build_stage(opts)
    t_build = time.perf_counter() - t0
    result = run_stage(built, opts.run_dir, progress=False)
    trained = sum(p.numel() for p in built.train_module.parameters() if p.requires_grad)
    return {"build_s": round(t_build, 1), "step_s": result.get("train_seconds"),
            "trained_params_M": None if trained is None else round(trained / 1e6, 1),
            "peak_memory_gib": round(peak_memory_gib(), 2), "final": result.get("final")}


def interventions(out: Path, task: str) -> None:
    from fawam.collect.interventions import collect_interventions

    collect_interventions(task, 1, out / "interventions", policy="scripted:privileged", progress=False,
                          image_width=256, image_height=192)


def one_chunk(out: Path, task: str) -> dict:
    """The decoder's checkpoint and the corrector through the control loop for one second."""
    from fawam.eval.config import EvalCommand
    from fawam.eval.rollout import TaskRunner
    from fawam.presets import EVAL_FIRST_SEED
    from fawam.runtime import ControlLoop, SafetyConfig

    cmd = EvalCommand(policy=str(out / "runs" / "action" / "final"),
                      corrector=str(out / "runs" / "residual" / "final"), tasks=(task,), trials=1, workers=1)
    reset_peak()
    runner = TaskRunner(task, cmd, render=True)
    try:
        t0 = time.perf_counter()
        with ControlLoop(runner.robot, runner.policy, runner.corrector, runner.runtime, SafetyConfig()) as loop:
            rollout = loop.run(seed=EVAL_FIRST_SEED, duration_s=1.0)
        wall = time.perf_counter() - t0
    finally:
        runner.close()
    chunks = rollout.summary["chunks"]
    return {"wall_s": round(wall, 1), "chunks_applied": chunks["applied"],
            "chunk_latency_median_s": chunks["inference_s"]["median"],
            "corrector_calls": rollout.summary["corrector"]["calls"], "peak_memory_gib": round(peak_memory_gib(), 2)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="runs/paper_one_step")
    ap.add_argument("--task", default="erase_whiteboard")
    ap.add_argument("--episodes", type=int, default=10, help="demonstrations collected (seed 9 is held out)")
    ap.add_argument("--batch-size", type=int, default=2, help="global batch of stages 0-2 and the VLAs")
    args = ap.parse_args()
    out = Path(args.out)
    device = torch.cuda.get_device_name(0) if torch.cuda.is_available() else f"CPU ({torch.get_num_threads()} threads)"
    report = {"device": device, "torch": torch.__version__, "batch_size": args.batch_size, "task": args.task,
              "stages": {}}
    t0 = time.perf_counter()
    data = collect(out, args.task, args.episodes)
    report["collect_s"] = round(time.perf_counter() - t0, 1)
    for stage, force in STAGES:
        name = stage if stage != "vla" else f"vla_{force}"
        report["stages"][name] = one_step(stage, force, data, out, args.task, args.batch_size)
        print(name, report["stages"][name], flush=True)
    t0 = time.perf_counter()
    interventions(out, args.task)
    report["interventions_s"] = round(time.perf_counter() - t0, 1)
    report["stages"]["residual"] = one_step("residual", "none", data, out, args.task, args.batch_size,
                                            {"epochs": 1, "max_steps_per_epoch": 1})
    print("residual", report["stages"]["residual"], flush=True)
    report["chunk"] = one_chunk(out, args.task)
    print("chunk", report["chunk"], flush=True)
    (out / "paper_one_step.json").write_text(json.dumps(report, indent=1))
    print(f"{'stage':14s} {'build (s)':>9s} {'step (s)':>9s} {'params (M)':>10s} {'peak (GiB)':>10s}")
    for name, r in report["stages"].items():
        print(f"{name:14s} {r['build_s']:9.1f} {r['step_s'] or 0:9.1f} {r['trained_params_M'] or 0:10.1f} "
              f"{r['peak_memory_gib']:10.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
