"""Latency of one full chunk prediction at the policy level: FawamPolicy.predict_chunk(obs) at
batch 1, i.e. input checks, normalisation, encoding the three camera images, the video model's
hidden states once, `action_steps` Euler steps of the decoder, un-normalisation and the
delta -> absolute pose conversion. Budget at the `small` preset: median <= 100 ms on this CPU
(the paper's action model runs at 1 Hz).

    python benchmarks/bench_policy.py --checkpoint runs/small/action/final --threads 1
    python benchmarks/bench_policy.py --preset small --threads 2          # untrained weights, same cost

The observations are real episode frames when --data is given, else random images of the right size.
"""

import argparse
import json
import os
import statistics
import time

import numpy as np
import torch


def observations(policy, data, n):
    H, W = policy.preset.image_hw
    instr = next(iter(policy.instructions.values()))
    if data:
        from fawam.data.store import EpisodeStore, load_episode
        from fawam.data.windows import EpisodeTimeline

        ep = load_episode(EpisodeStore(data).episodes()[0])
        tl, imgs = EpisodeTimeline.from_episode(ep), ep.images()
        ts = np.linspace(0, tl.num_frames - 1, n).astype(int)
        return [{"images": {c: imgs[c][t] for c in policy.windows.cameras}, "wrench": tl.wrench_window(t),
                 "proprio": ep.frames["proprio"][t], "instruction": ep.meta["instruction"]} for t in ts]
    rng = np.random.default_rng(0)
    return [{"images": {c: rng.integers(0, 256, (H, W, 3), dtype=np.uint8) for c in policy.windows.cameras},
             "wrench": rng.normal(size=(policy.windows.wrench_window, 6)), "proprio": rng.normal(size=12),
             "instruction": instr} for _ in range(n)]


def untrained_policy(preset):
    from fawam.data.normalize import Normalizer, Stats
    from fawam.policies.fawam_policy import FawamPolicy, build_models
    from fawam.presets import WINDOW_PRESETS, model_preset

    p = model_preset(preset)
    rng = np.random.default_rng(0)
    stats = lambda d: Stats.of(rng.normal(size=(100, d)))  # noqa: E731
    norm = Normalizer({"latent": stats(p.autoencoder.latent_channels), "action": stats(6), "proprio": stats(12),
                       "wrench": stats(6)})
    return FawamPolicy(p, WINDOW_PRESETS[preset], norm, {"erase_whiteboard": "erase the ink from the whiteboard"},
                       build_models(p), action_steps=10)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--checkpoint", help="an action-stage checkpoint (default: untrained weights of --preset)")
    ap.add_argument("--preset", default="small")
    ap.add_argument("--data", help="episode store for real observations")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--iters", type=int, default=50)
    ap.add_argument("--warmup", type=int, default=5)
    ap.add_argument("--out", help="write the result JSON here")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    from fawam.policies.fawam_policy import FawamPolicy

    policy = FawamPolicy.from_pretrained(args.checkpoint) if args.checkpoint else untrained_policy(args.preset)
    obs = observations(policy, args.data, args.iters + args.warmup)
    policy.reset()
    times = []
    for i, o in enumerate(obs):
        t = time.perf_counter()
        policy.predict_chunk(o)
        if i >= args.warmup:
            times.append(time.perf_counter() - t)
    times.sort()
    # Breakdown on the last observation.
    o = obs[-1]
    with torch.inference_mode():
        t = time.perf_counter()
        for _ in range(10):
            policy.encode_images(o["images"])
        enc = (time.perf_counter() - t) / 10
    res = {"checkpoint": args.checkpoint, "preset": args.preset if not args.checkpoint else None,
           "threads": torch.get_num_threads(), "iters": len(times), "action_steps": policy.action_steps,
           "median_ms": round(1e3 * statistics.median(times), 2), "p90_ms": round(1e3 * times[int(0.9 * (len(times) - 1))], 2),
           "min_ms": round(1e3 * times[0], 2), "encode_images_ms": round(1e3 * enc, 2),
           "load_avg_1min": os.getloadavg()[0], "budget_ms": 100.0}
    res["within_budget"] = res["median_ms"] <= res["budget_ms"]
    print(json.dumps(res, indent=1))
    if args.out:
        with open(args.out, "w") as f:
            json.dump(res, f, indent=1)


if __name__ == "__main__":
    main()
