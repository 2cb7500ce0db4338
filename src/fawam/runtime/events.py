"""The rollout's event log: one JSON object per line, in the order things happened.

Every event carries `event` (its kind), `t_sim_s` (the loop's clock: tick / wrench rate since
the rollout's start, simulated seconds on the sim) and `t_wall_s` (wall seconds since the
rollout started, monotonic). Kinds written by the loop:

    rollout_start   configs, seed, robot description
    chunk_request   id, obs time
    chunk_arrival   id, measured inference time, splice index, or the reason it was rejected / late
    chunk_deadline  a chunk not in by its deadline: id, misses of the request and in a row, response
    chunk_deferred  a request due while the previous one is still in flight
    chunk_discarded / chunk_abandoned   a request in flight at the end, dropped / left running
    corrector       chunk id, step, gate, kappa, residual norms, call time
    safety          reason (wrench_limit, wrench_nonfinite, wrench_stale, ...), response, details
    safety_clear    a hold that ended, and how many ticks it lasted
    rollout_end     final robot status and the summary

Non-finite floats are written as the strings "nan", "inf", "-inf" so every line is valid JSON
(fawam.files.to_jsonable).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from fawam.files import to_jsonable


class EventLog:
    """Events kept in memory (`events`) and, given a path, appended to a JSON-lines file."""

    def __init__(self, path: str | Path | None = None, keep: bool = True):
        self.path = Path(path) if path is not None else None
        self.keep = keep
        self.events: list[dict] = []
        self._file = None
        self._t0_wall = time.perf_counter()
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, "w", encoding="utf-8")

    def start_clock(self) -> None:
        self._t0_wall = time.perf_counter()

    def wall_s(self) -> float:
        return time.perf_counter() - self._t0_wall

    def emit(self, event: str, t_sim_s: float, **fields) -> dict:
        rec = {"event": event, "t_sim_s": float(t_sim_s), "t_wall_s": self.wall_s()}
        rec.update(fields)
        rec = to_jsonable(rec)
        if self.keep:
            self.events.append(rec)
        if self._file is not None:
            self._file.write(json.dumps(rec) + "\n")
        return rec

    def of(self, kind: str) -> list[dict]:
        return [e for e in self.events if e["event"] == kind]

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


def read_events(path: str | Path) -> list[dict]:
    with open(path, encoding="utf-8") as f:
        return [json.loads(line) for line in f if line.strip()]
