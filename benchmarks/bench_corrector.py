"""Speed of one residual-corrector step, batch 1, on the CPU (issue 4: p99 <= 1 ms, so it could run
at the full 120 Hz wrench rate, 12x the paper's 10 Hz).

One step = what the runtime does per corrector call: filter the wrench samples that arrived since
the last call (fawam.signal.WrenchFilter, kept state; 1 sample at 120 Hz, 12 at 10 Hz), push them
into the 60-sample windows (measured and predicted), then LearnedCorrector.step: the inputs
(corrector_features: chunk preview, tracking error at the step ends), normalise, force encoder
-> c_t, dual-head MLP, unnormalise. The paper's sizes
(Enc_f 360 -> 256 -> 256 -> 256, MLP 448 -> 256 -> 256 -> heads, H_e = H_p = H_r = 10), one torch
thread; the weights are a fresh corrector's (speed does not depend on them) unless --ckpt is given.
It reports wall-clock percentiles (the target) and the step's own thread CPU time: on a shared,
loaded machine the wall p99 measures the scheduler (a step preempted by other processes), the
CPU-time p99 what the step itself costs; the load average is printed beside them.

    python benchmarks/bench_corrector.py                    # both rates, 5000 steps each
    python benchmarks/bench_corrector.py --ckpt runs/corrector/residual/final --json out.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np
import torch

from fawam.data.normalize import Normalizer, Stats
from fawam.models.residual import ResidualConfig, ResidualCorrector, norm_names
from fawam.policies.residual_corrector import LearnedCorrector
from fawam.runtime.corrector import CorrectorInputs
from fawam.signal import WrenchFilter

TARGET_P99_MS = 1.0


def fresh_corrector(variant: str) -> LearnedCorrector:
    torch.manual_seed(0)
    c = ResidualConfig(variant=variant)
    unit = {n: Stats(np.zeros(d), np.ones(d), -np.ones(d), np.ones(d), 1)
            for n, d in (("wrench", 6), ("wrench_error", 6), ("base_delta", 6), ("proprio", 12), ("residual", 6))}
    return LearnedCorrector(ResidualCorrector(c), Normalizer({n: unit[n] for n in norm_names(c)}))


def bench(corrector: LearnedCorrector, samples_per_call: int, steps: int, warmup: int = 200, seed: int = 0) -> dict:
    c = corrector.config
    rng = np.random.default_rng(seed)
    filt = WrenchFilter()
    window = np.zeros((c.force.window, 6))
    chunk = rng.normal(0, 0.01, (30, 6)) + np.array([0.0, 0.0, 0.1, 0, 0, 0])
    wrenches = rng.normal(0, 1, (30, 6))
    pred_window = np.zeros((c.force.window, 6))
    proprio = np.concatenate([chunk[0], np.zeros(6)])
    raw = rng.normal([0, 0, 8, 0, 0, 0], 0.3, (steps + warmup, samples_per_call, 6))  # tared sensor samples
    times, cpu = np.empty(steps), np.empty(steps)
    for i in range(steps + warmup):
        t0, c0 = time.perf_counter(), time.thread_time()
        new = filt(raw[i])                                              # [n, 6] filtered, state kept
        window = np.concatenate([window[len(new):], new])               # the last 60 samples
        step = (i * samples_per_call // 4) % len(chunk)                 # the chunk step: 4 samples a step
        pred_window = np.concatenate([pred_window[len(new):], np.tile(wrenches[step], (len(new), 1))])
        residual, gate = corrector.step(CorrectorInputs(window, pred_window, chunk, wrenches, step, proprio))
        dt, dc = time.perf_counter() - t0, time.thread_time() - c0
        if i >= warmup:
            times[i - warmup], cpu[i - warmup] = dt, dc
    ms, cpu_ms = times * 1e3, cpu * 1e3
    return {"samples_per_call": samples_per_call, "calls_hz": 120 // samples_per_call, "steps": steps,
            "median_ms": float(np.median(ms)), "p99_ms": float(np.percentile(ms, 99)), "max_ms": float(ms.max()),
            "cpu_median_ms": float(np.median(cpu_ms)), "cpu_p99_ms": float(np.percentile(cpu_ms, 99)),
            "load_avg_1min": float(os.getloadavg()[0]), "cores": os.cpu_count(),
            "meets_p99_target": bool(np.percentile(ms, 99) <= TARGET_P99_MS)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--ckpt", help="a corrector checkpoint (default: a fresh corrector of the paper's sizes)")
    p.add_argument("--variant", choices=("full", "res_only"), default="full")
    p.add_argument("--steps", type=int, default=5000)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--json", help="write the results here")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    corrector = LearnedCorrector.from_pretrained(args.ckpt) if args.ckpt else fresh_corrector(args.variant)
    results = []
    for n in (1, 12):                                                   # 120 Hz and the paper's 10 Hz
        r = bench(corrector, n, args.steps)
        results.append(r)
        print(f"corrector step at {r['calls_hz']:3d} Hz ({n:2d} new samples): wall median {r['median_ms']:.3f} ms, "
              f"p99 {r['p99_ms']:.3f} ms, max {r['max_ms']:.3f} ms (target p99 <= {TARGET_P99_MS} ms: "
              f"{'ok' if r['meets_p99_target'] else 'MISS'}); own CPU time median {r['cpu_median_ms']:.3f} ms, "
              f"p99 {r['cpu_p99_ms']:.3f} ms [load {r['load_avg_1min']:.1f} on {r['cores']} cores]", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"results": results, "variant": corrector.config.variant, "ckpt": args.ckpt,
                       "threads": args.threads, "torch": torch.__version__, "cpu": platform.processor() or platform.machine(),
                       "command": "python benchmarks/bench_corrector.py" + (f" --ckpt {args.ckpt}" if args.ckpt else "")},
                      f, indent=1)


if __name__ == "__main__":
    main()
