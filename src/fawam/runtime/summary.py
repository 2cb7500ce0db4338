"""A rollout's summary (summary.json beside the event log, and `Rollout.summary`): how long it
ran, what it counted, the chunks' timing and deadlines, the corrector's and the hook's use, the
safety layer's holds and clips, the robot's final status, what ended it early (`error`, None
when nothing did), and the configs, so every number is traceable to the run that made it;
and `Rollout`, what `ControlLoop.run` returns."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fawam.files import to_jsonable

COUNTS = ("wrench_samples", "observations", "observe_errors", "chunks_applied", "chunks_rejected", "chunks_late",
          "chunks_discarded", "deadlines_missed", "requests_deferred", "corrector_calls", "corrector_skipped",
          "corrector_errors", "gate_activations", "ticks_with_residual", "hook_calls", "hook_replaced")   # loop.counts


@dataclass
class Rollout:
    summary: dict
    events: list[dict]
    trace: dict[str, np.ndarray] | None = None   # fawam.runtime.trace, if recorded
    log_dir: Path | None = None


def rollout_summary(loop, seed, status: dict, meta) -> dict:
    """The summary of the rollout `loop` (a fawam.runtime.ControlLoop) has just run."""
    wall = time.perf_counter() - loop.wall_start
    sim = loop.k / loop.hz
    inf = np.array(loop.inference_s) if loop.inference_s else np.zeros(0)
    c = loop.counts
    return {
        "seed": seed, "ticks": loop.k, "sim_time_s": sim, "wall_time_s": wall,
        "sim_per_wall": sim / wall if wall > 0 else None,
        "wrench_samples": c["wrench_samples"], "observations": c["observations"],
        "observe_errors": c["observe_errors"],
        "chunks": {"requested": loop.n_requests, "applied": c["chunks_applied"], "rejected": c["chunks_rejected"],
                   "discarded": c["chunks_discarded"], "deferred_requests": c["requests_deferred"],
                   "late": c["chunks_late"], "deadline_missed": c["deadlines_missed"],
                   "deadline_s": loop.timing.deadline_s, "deadline_clock": loop.timing.clock,
                   "abandoned": loop.abandoned,
                   "starts": loop.chunk_starts,
                   "inference_s": {"mean": float(inf.mean()) if len(inf) else None,
                                   "median": float(np.median(inf)) if len(inf) else None,
                                   "max": float(inf.max()) if len(inf) else None}},
        "corrector": {"type": type(loop.corrector).__name__, "hz": loop.config.corrector_hz,
                      "calls": c["corrector_calls"], "skipped": c["corrector_skipped"],
                      "errors": c["corrector_errors"], "gate_activations": c["gate_activations"],
                      "ticks_with_residual": c["ticks_with_residual"], "tau": loop.config.tau},
        "hook": {"type": type(loop.hook).__name__ if loop.hook is not None else None,
                 "calls": c["hook_calls"], "replaced": c["hook_replaced"]},
        "safety": {r: v for r, v in loop.safety.counts.items() if v["onsets"] or v["ticks"]},
        "status": status, "error": loop.error, "latency_aware": loop.config.latency_aware,
        "config": loop.config.to_dict(), "safety_config": loop.safety_config.to_dict(), "meta": meta,
    }


def write_summary(log_dir: Path, summary: dict) -> None:
    (Path(log_dir) / "summary.json").write_text(json.dumps(to_jsonable(summary), indent=2))
