"""stages.json: what each step of a reproduction did, when, and how long it took; and the
one-line-per-step progress with an ETA drawn from those wall times.

The ledger records, it does not decide: a step is skipped because its artifact is complete
(fawam.reproduce.steps.done), and a ledger entry whose artifact has gone is run again. An entry:

    {"status": "done" | "failed" | "blocked", "wall_s": 812.4, "units": 288000, "rate_key": "train_action",
     "finished_at": "2026-...Z", "detail": {...}, "error": "...", "needs": [...]}

A rerun that finds a step complete keeps its entry (and its wall time) and adds `checked_at`. A
training resumed across processes (a stop, a kill) counts the training time of the earlier ones as
its metrics.csv records it (`detail.train_seconds_before`, fawam.train.trainer.trained_seconds), so
its wall time is the run's, not its last process's; their start-up time is not counted.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from fawam.files import write_text_atomic


def now_iso() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


class Ledger:
    def __init__(self, path: Path):
        self.path = Path(path)
        try:
            self.data = json.loads(self.path.read_text())
        except (OSError, ValueError):
            self.data = {}
        self.data.setdefault("stages", {})

    @property
    def stages(self) -> dict:
        return self.data["stages"]

    def record(self, name: str, **entry) -> None:
        self.stages[name] = {**entry, "finished_at": now_iso()}
        self.save()

    def done(self, name: str, step, wall_s: float, detail: dict) -> None:
        """A step that ran, with the wall time of this invocation; an evaluation that ran no episode
        (its records were all there) keeps the time of the run that made them, if one is recorded."""
        old = self.stages.get(name) or {}
        if detail.get("episodes_run") == 0 and old.get("status") == "done" and old.get("wall_s"):
            wall_s, detail = old["wall_s"], {**detail, "note": "no episode ran; wall time of the run that made them"}
        self.record(name, status="done", wall_s=round(wall_s, 2), units=step.units, rate_key=step.rate_key,
                    detail=detail)

    def checked(self, name: str, step) -> None:
        """A step found complete: its old entry stays. A step completed outside this ledger gets one
        without a wall time (the ETA does not count it)."""
        old = self.stages.get(name)
        if old is None or old.get("status") != "done":
            old = {"status": "done", "wall_s": None, "units": step.units, "rate_key": step.rate_key,
                   "detail": {"note": "found complete; not run by this ledger"}}
        self.stages[name] = {**old, "checked_at": now_iso()}
        self.save()

    def save(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        write_text_atomic(self.path, json.dumps(self.data, indent=1, sort_keys=True))

    def rates_s(self) -> dict[str, float]:
        """Seconds per unit of work by rate key, over every timed step that finished."""
        total: dict[str, list[float]] = {}
        for e in self.stages.values():
            if e.get("status") == "done" and e.get("wall_s") and e.get("units"):
                t = total.setdefault(e["rate_key"], [0.0, 0.0])
                t[0] += e["wall_s"]
                t[1] += e["units"]
        return {k: s / u for k, (s, u) in total.items() if u > 0}


def format_s(seconds: float) -> str:
    seconds = int(round(seconds))
    h, rest = divmod(seconds, 3600)
    return f"{h}h{rest // 60:02d}m" if h else f"{rest // 60}m{rest % 60:02d}s"


def eta(pending: list, rates_s: dict[str, float]) -> str:
    """The time the pending steps will take at the measured rates; steps of a kind not timed yet
    are counted apart rather than guessed."""
    known = sum(s.units * rates_s[s.rate_key] for s in pending if s.rate_key in rates_s)
    unknown = sum(s.rate_key not in rates_s for s in pending)
    text = f"ETA {format_s(known)}" if pending else "ETA 0m00s"
    return text + (f" + {unknown} step(s) not yet timed" if unknown else "")


class StageProgress:
    """One line per step (start and outcome, with the ETA of the rest); with `bar`, a tqdm bar over
    the steps under the steps' own bars (training steps, episodes). Without it, plain log lines."""

    def __init__(self, total: int, bar: bool):
        self.total, self.index = total, 0
        self.bar = None
        if bar:
            from tqdm import tqdm

            self.bar = tqdm(total=total, desc="reproduce", unit="step", dynamic_ncols=True, position=0)

    def _write(self, line: str) -> None:
        if self.bar is not None:
            self.bar.write(line, file=sys.stderr)
        else:
            print(line, file=sys.stderr, flush=True)

    def start(self, step, eta_text: str) -> None:
        self.index += 1
        self._write(f"[{self.index}/{self.total}] {step.name}: {step.label} ... ({eta_text})")
        if self.bar is not None:
            self.bar.set_postfix_str(f"{step.name}; {eta_text}", refresh=True)

    def end(self, step, status: str, wall_s: float | None, note: str = "") -> None:
        t = f" in {format_s(wall_s)}" if wall_s is not None else ""
        self._write(f"[{self.index}/{self.total}] {step.name}: {status}{t}{': ' + note if note else ''}")
        if self.bar is not None:
            self.bar.update(1)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
