"""Seconds per training step of candidate model shapes on this machine: stage 1 (video), stage 2
(the FAWAM decoder) and the pi0.5-style and ForceVLA-style VLAs, each through the real trainer on
a few episodes per task. It sized the `compact` preset (fawam.presets; docs/results/budget_v1).

    python benchmarks/budget_shapes.py --data runs/budget/data/demos_noisy_force
    python benchmarks/budget_shapes.py --data ... --shapes small compact tokens1 --steps 12 --json out.json

Shapes: the registered presets `small` and `compact`, and these candidates (fields not named are
small's): tokens1 (1 memory + 1 future frame, small's widths), narrow1 (1 + 1 frames at
compact's video width, decoder 96 x 4) and min1 (1 + 1 frames, compact's widths, a 128-wide force
encoder). The first `--warmup` steps are left out; run it when nothing else runs (it prints the
load average).
"""

import argparse
import csv
import json
import os
import tempfile

import torch

import fawam.presets as P

CANDIDATES = {   # name: (memory, future, video dim, depth, heads, decoder dim, depth, heads, force encoder dim)
    "tokens1": (1, 1, 192, 6, 3, 96, 6, 2, 256),
    "narrow1": (1, 1, 128, 4, 2, 96, 4, 2, 256),
    "min1": (1, 1, 128, 4, 2, 64, 4, 2, 128),
}
MEASURED = (("video", "none"), ("action", "none"), ("vla", "none"), ("vla", "forcevla"))


def register(name, mem, fut, vdim, vdepth, vheads, adim, adepth, aheads, fdim) -> None:
    """A candidate shape in the preset tables for this process only (small's budgets and data)."""
    import dataclasses

    from fawam.models import ActionDiTConfig, ForceEncoderConfig

    def model():
        m = P.model_preset("small")
        m.video = dataclasses.replace(m.video, memory_frames=mem, future_frames=fut, hidden_dim=vdim, depth=vdepth,
                                      num_heads=vheads)
        m.action = ActionDiTConfig(chunk_len=30, hidden_dim=adim, depth=adepth, num_heads=aheads, video_dim=vdim,
                                   force=ForceEncoderConfig(hidden_dim=fdim, out_dim=fdim))
        m.validate()
        return m

    P.MODEL_PRESETS[name] = model
    P.WINDOW_PRESETS[name] = dataclasses.replace(P.WINDOW_PRESETS["small"], memory_frames=mem, future_frames=fut,
                                                 future_stride=30 // fut)
    P.VLA_SIZES[name] = dict(prefix_dim=vdim, prefix_depth=vdepth, prefix_heads=vheads, hidden_dim=adim,
                             depth=adepth, num_heads=aheads, force_hidden_dim=fdim)
    for table in (P.TRAIN_PRESETS, P.COLLECT_PRESETS, P.RESIDUAL_EPOCHS):
        table[name] = table["small"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="a demonstration store (fawam collect --preset small)")
    ap.add_argument("--shapes", nargs="+", default=["small", "compact", *CANDIDATES])
    ap.add_argument("--steps", type=int, default=12)
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json", help="also write the table here")
    args = ap.parse_args()
    for name, shape in CANDIDATES.items():
        register(name, *shape)
    from fawam.train.stages import RunOptions, build_stage
    from fawam.train.trainer import run_stage

    torch.set_num_threads(args.threads)
    out = tempfile.mkdtemp(prefix="budget_shapes_")
    report = {"threads": args.threads, "steps": args.steps, "load_avg_1min_start": os.getloadavg()[0], "shapes": {}}

    def opts(shape, stage, force="none", steps=None):
        return RunOptions(stage=stage, preset=shape, data=args.data, out=f"{out}/{shape}", vla_force=force,
                          max_episodes_per_task=3, overrides={"steps": steps or args.steps, "log_every": 1,
                                                              "ckpt_every": 10**6, "eval_every": 0})

    ae = opts(args.shapes[0], "ae", steps=4)     # one autoencoder: every shape here shares small's
    run_stage(build_stage(ae), ae.run_dir, progress=False)
    for shape in args.shapes:
        row = {}
        if shape != args.shapes[0]:
            os.makedirs(f"{out}/{shape}", exist_ok=True)
            os.symlink(ae.run_dir, f"{out}/{shape}/ae")
        for stage, force in MEASURED:
            o = opts(shape, stage, force)
            built = build_stage(o)
            run_stage(built, o.run_dir, progress=False)
            with open(o.run_dir / "metrics.csv") as f:
                rates = sorted(float(r["samples_per_s"]) for r in list(csv.DictReader(f))[args.warmup:])
            median = rates[len(rates) // 2]
            name = stage if stage != "vla" else f"vla_{force}"
            row[name] = {"batch_size": built.cfg.batch_size, "s_per_step": round(built.cfg.batch_size / median, 4)}
        report["shapes"][shape] = row
        print(f"{shape:9s} " + "  ".join(f"{k} {v['s_per_step']:.3f} s/step (batch {v['batch_size']})"
                                          for k, v in row.items()), flush=True)
    report["load_avg_1min_end"] = os.getloadavg()[0]
    if args.json:
        with open(args.json, "w") as f:
            json.dump(report, f, indent=1)
    print(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
