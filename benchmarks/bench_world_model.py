"""Held-out evaluation of a trained run: world model vs copying the last memory frame (latent and
pixel MSE, PNGs of decoded predictions), action and wrench MSE of the decoder vs holding the
current pose / wrench. Writes <run>/eval_<run-name>.json with config, seeds and git commit.

    python benchmarks/bench_world_model.py --out runs/small --data data/demos --threads 2

Same as `fawam train --evaluate --out runs/small`; see fawam.train.evaluate for the definitions.
"""

import argparse
import json

import torch

from fawam.train.evaluate import evaluate_run
from fawam.train.stages import RunOptions


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="runs/small", help="run root holding <run-name>/final")
    ap.add_argument("--run-name", default="action")
    ap.add_argument("--data", default="data/demos")
    ap.add_argument("--preset", default="small")
    ap.add_argument("--windows", type=int, default=240)
    ap.add_argument("--pngs", type=int, default=6)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json", help="output path (default <out>/eval_<run-name>.json)")
    ap.add_argument("--decoder-only", action="store_true", help="skip the world model (decoder ablations)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    opts = RunOptions(stage="action", preset=args.preset, data=args.data, out=args.out, run_name=args.run_name)
    report = evaluate_run(opts, out_path=args.json, max_windows=args.windows, pngs=args.pngs, seed=args.seed,
                          world_model=not args.decoder_only)
    print(json.dumps(report["summary"], indent=1))


if __name__ == "__main__":
    main()
