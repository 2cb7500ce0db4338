"""The multi-rate closed loop (SPEC 6, paper Sec. 3.3): robot <- safety <- corrector <- chunks.

One loop iteration is one wrench period (tick k, 1/120 s). Rates are whole numbers of ticks:

    every tick              ingest the newest wrench sample (120 Hz), build the command, send it
    every 4 ticks           observe (images + proprio, 30 Hz); one chunk action lasts 4 ticks
    every 12 ticks          corrector step (10 Hz; any divisor of 120 Hz up to 120 Hz)
    every 120 ticks         request a chunk (1 Hz: chunk_len 30 actions at 30 Hz)

In tick k the loop: observes (if due), requests a chunk (if due and none is in flight), takes an
arrived chunk, runs the corrector (if due), then commands

    base     = chunk.actions[(k - k_obs) // 4]     (zero-order hold of the 30 Hz actions)
    executed = base + residual[step - step_c]      iff the last corrector gate > tau, else base
    executed = hook.on_command(executed, ...)      on action-step boundaries, if a hook replaces it
    command  = safety.filter(executed)

and advances the robot one wrench period, after which it reads the new sample. The command hook
(fawam.runtime.hook; the simulated intervention operator) is optional; its replacement holds for
the action step it was given.

Chunks. Inference runs on a worker thread (`ChunkWorker`); the loop never waits for it except in
the ideal simulation mode below. A chunk carries the tick of the observation it was computed
from; wherever it arrives it is *spliced at the current step*: the step index is the time elapsed
since its observation, so actions meant for instants that have passed are skipped. Until it
arrives the previous chunk keeps executing; past the previous chunk's end (or before the first
chunk, or after a rejected one) the safety layer holds the last command ("no_chunk").

Time of inference has three modes (realtime robot, ideal and latency-aware simulation), and a
chunk not in by its deadline is missing: fawam.runtime.timing. A missed deadline is logged
("chunk_deadline"), the robot holds as for any missing chunk, the late result is discarded and
the next request goes out when the call returns; `max_missed_deadlines` in a row end the rollout
with summary["error"] = {"reason": "policy_hung", ...}, the robot held. The loop never waits on
the policy past a deadline: not during the rollout, not at its end, not in `close()`; a call
still running then is left on its thread (ChunkWorker) and the next `run()` refuses to start
(PolicyHungError) unless it returns within one more deadline.

This module keeps the tick and the chunk lifecycle; the sample window, the predicted wrench aligned
to it and the corrector's inputs are fawam.runtime.sensing's, the per-tick trace fawam.runtime.trace's.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fawam.runtime.config import RuntimeConfig
from fawam.runtime.corrector import NullCorrector, Residual, apply_residual, call_corrector
from fawam.runtime.events import EventLog
from fawam.runtime.hook import StepView, checked_command
from fawam.runtime.policy import ChunkWorker, PolicyHungError, reset_policy, snapshot
from fawam.runtime.safety import SafetyConfig, SafetyLayer, check_chunk
from fawam.runtime.sensing import Sensing
from fawam.runtime.splice import blend_splice
from fawam.runtime.summary import COUNTS, Rollout, rollout_summary, write_summary
from fawam.runtime.timing import ChunkTiming
from fawam.runtime.trace import Trace


@dataclass
class Chunk:
    id: int
    obs_tick: int
    actions: np.ndarray            # [T, 6]
    wrenches: np.ndarray | None    # [T, 6]
    start_tick: int
    obs_time_s: float              # loop clock at the observation


class ControlLoop:
    """Runs rollouts of `policy` (+ `corrector`) on `robot` through the safety layer.

        loop = ControlLoop(SimRobot(env), policy, corrector, RuntimeConfig(), SafetyConfig(), hook=None)
        rollout = loop.run(seed=0, duration_s=10.0, log_dir="runs/x")   # events.jsonl + summary.json
    """

    def __init__(self, robot, policy, corrector=None, config: RuntimeConfig | None = None,
                 safety: SafetyConfig | None = None, hook=None):
        self.robot, self.policy, self.hook = robot, policy, hook
        self.corrector = corrector if corrector is not None else NullCorrector()
        self.config = config or RuntimeConfig()
        self.safety_config = safety or SafetyConfig()
        self.hz = float(robot.wrench_hz)
        self.tick_of = self.config.ticks(self.hz)
        self.safety_config.validate()
        self.worker = ChunkWorker(policy)
        self.timing = ChunkTiming(self.config, bool(robot.realtime))

    def close(self) -> None:
        """Returns at once, even with the policy hung inside a call (see ChunkWorker)."""
        self.worker.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # ---- one rollout -----------------------------------------------------------------------------
    def run(self, seed: int | None = None, options: dict | None = None, duration_s: float | None = None,
            log_dir: str | Path | None = None, meta: dict | None = None) -> Rollout:
        cfg, robot = self.config, self.robot
        self._take_leftover()
        log_dir = Path(log_dir) if log_dir is not None else None
        self.log = EventLog(log_dir / "events.jsonl" if log_dir is not None else None)
        self.safety = SafetyLayer(self.safety_config, robot.workspace_lo, robot.workspace_hi, emit=self._emit)
        n_ticks = None if duration_s is None else int(round(duration_s * self.hz))
        self._init_state()
        robot.reset(seed=seed, options=options)      # first: a policy may read the new episode
        reset_policy(self.policy, seed)
        self.corrector.reset()
        if self.hook is not None:
            self.hook.reset()
        self._t0_robot = robot.time_s()
        self.log.start_clock()
        self.log.emit("rollout_start", 0.0, seed=seed, options=options, config=cfg.to_dict(),
                      safety=self.safety_config.to_dict(), ticks=self.tick_of, wrench_hz=self.hz,
                      robot=type(robot).__name__, realtime=bool(robot.realtime),
                      corrector=type(self.corrector).__name__, policy=type(self.policy).__name__,
                      hook=type(self.hook).__name__ if self.hook is not None else None, meta=meta)
        self._ingest(robot.read_wrench(), count=False)  # the reset sample: the window's newest entry, not a tick's
        status: dict[str, Any] = {"done": False}
        try:
            while n_ticks is None or self.k < n_ticks:
                self._tick()
                status = dict(robot.status())
                self.k += 1
                if status.get("done") or self.error is not None:
                    break
        except Exception as e:
            self.log.emit("error", self._now(), error=f"{type(e).__name__}: {e}")
            self.log.close()
            self._drain()
            raise
        self._drain()
        summary = rollout_summary(self, seed, status, meta)
        self.log.emit("rollout_end", self._now(), status=status, summary=summary)
        self.log.close()
        if log_dir is not None:
            write_summary(log_dir, summary)
        trace = self._trace.arrays() if cfg.record_trace else None
        return Rollout(summary, self.log.events, trace, log_dir)

    def _init_state(self) -> None:
        self.k = 0
        self.sensing = Sensing(self.config.wrench_window)
        self.obs, self.obs_tick, self.obs_time_s = None, -1, 0.0
        self.chunk: Chunk | None = None
        self.residual: Residual | None = None
        self._hooked: np.ndarray | None = None   # the hook's command for the current action step
        self._last_base: np.ndarray | None = None  # the chunk action of the last tick that had one
        self.next_request_tick, self.request_tick, self.request_obs_tick = 0, -1, -1
        self.request_time_s = self.request_obs_time_s = 0.0
        self.request_misses = self.missed_in_a_row = 0   # deadlines missed by the call in flight / in a row
        self.error: dict | None = None                   # what ended the rollout early, if anything
        self.abandoned: int | None = None                # a request left running at the end
        self.n_requests = 0
        self.chunk_starts: list[dict] = []
        self.inference_s: list[float] = []
        self.counts = dict.fromkeys(COUNTS, 0)
        self._trace = Trace()
        self._now_k, self._now_s = -1, 0.0
        self.wall_start = time.perf_counter()

    # ---- the tick --------------------------------------------------------------------------------
    def _tick(self) -> None:
        k, t = self.k, self.tick_of
        if k % t["obs"] == 0:
            self._observe()
        if self.worker.pending:
            self._resolve()
        if k >= self.next_request_tick and self.obs is not None:
            if not self.worker.pending:
                self._request()
                self._resolve()
            elif k == self.next_request_tick:  # the previous inference is still running: request when it is done
                self.counts["requests_deferred"] += 1
                self._emit("chunk_deferred", in_flight=self.worker.request_id)
        if k % t["corrector"] == 0:
            self._correct()
        base, step = self._base()
        self._last_base = base if base is not None else self._last_base
        row = self.residual.row(self.chunk.id, step) if base is not None and self.residual is not None else None
        executed = apply_residual(base, row)      # base itself when no residual row applies
        corrected = row is not None
        self.counts["ticks_with_residual"] += int(corrected)
        if self.hook is not None and k % t["action"] == 0:
            self._hooked = self._call_hook(executed, base, step)
        if self._hooked is not None:
            executed = self._hooked
        command = self.safety.filter(executed, self.robot.time_s())
        if command is not None:
            self.robot.command(command)
        self.robot.advance()
        sample = self._ingest(self.robot.read_wrench())
        if self.config.record_trace:
            self._trace.record(k / self.hz, base, executed, command, corrected, self._hooked is not None,
                               -1 if self.chunk is None else self.chunk.id, step, sample, self._t0_robot)

    def _base(self) -> tuple[np.ndarray | None, int]:
        """The chunk action for this tick (zero-order hold), or None past the chunk's end."""
        c = self.chunk
        if c is None:
            return None, -1
        step = self._step_of(c)
        if step >= len(c.actions):
            return None, step
        return c.actions[step], step

    # ---- sensing -------------------------------------------------------------------------------
    def _ingest(self, raw_sample, count: bool = True):
        """Check the robot's newest read; a new valid sample enters the window (and is returned)."""
        s = self.safety.ingest(raw_sample)
        if s is None:
            return None
        self.counts["wrench_samples"] += int(count)
        c = self.chunk
        has_pred = c is not None and c.wrenches is not None   # else the window's prediction is the measurement
        self.sensing.push(s, *((c.wrenches, self._steps_at(c, s.t_s)) if has_pred else ()))
        return s

    def _observe(self) -> None:
        try:
            obs = self.robot.observe()
        except Exception as e:  # noqa: BLE001 - a camera failure is a missing frame, not a crash
            self.counts["observe_errors"] += 1
            self._emit("observe_error", error=f"{type(e).__name__}: {e}")
            return
        if isinstance(obs, dict):
            obs = dict(obs)
            obs["wrench"] = self.sensing.window().astype(np.float32)  # the runtime's own 120 Hz window
        self.obs, self.obs_tick, self.obs_time_s = obs, self.k, self._now()
        self.counts["observations"] += 1

    # ---- chunks ----------------------------------------------------------------------------------
    def _request(self) -> None:
        rid = self.n_requests
        self.n_requests += 1
        self.request_tick, self.request_obs_tick = self.k, self.obs_tick
        self.request_time_s, self.request_obs_time_s = self._now(), self.obs_time_s
        self.request_misses = 0
        self.worker.submit(rid, snapshot(self.obs))
        period = self.tick_of["chunk"]
        while self.next_request_tick <= self.k:
            self.next_request_tick += period
        self._emit("chunk_request", id=rid, obs_t_s=self.obs_time_s)

    def _resolve(self) -> None:
        """Take the chunk in flight if it has arrived (on the mode's clock), or count a missed deadline."""
        w = self.worker
        due = self.k == self.request_tick or self.k >= self.next_request_tick
        since = self._now() - self.request_time_s if self.robot.realtime else (self.k - self.request_tick) / self.hz
        verdict = self.timing.poll(w, since, due, self.request_misses)
        if verdict == "missed":
            self._miss()
        elif verdict == "arrived" and self.request_misses:
            self._late(w.take())
        elif verdict == "arrived":
            self.missed_in_a_row = 0
            self._arrive(w.take())

    def _miss(self) -> None:
        self.request_misses += 1
        self.missed_in_a_row += 1
        self.counts["deadlines_missed"] += 1
        n, deadline_s, rid = self.missed_in_a_row, self.timing.deadline_s, self.worker.request_id
        ends = n >= self.config.max_missed_deadlines
        self._emit("chunk_deadline", id=rid, missed=self.request_misses, in_a_row=n, deadline_s=deadline_s,
                   clock=self.timing.clock, wall_s=self.worker.elapsed_s(), response="end_rollout" if ends else "hold")
        if ends:
            self.error = {"reason": "policy_hung", "missed_deadlines": n, "deadline_s": deadline_s,
                          "message": f"no chunk within the {deadline_s:g} s deadline ({self.timing.clock} clock) "
                                     f"{n} times in a row; request {rid} still running after "
                                     f"{self.worker.elapsed_s():.3g} s wall; the robot was held"}

    def _late(self, res) -> None:
        self.inference_s.append(res.inference_s)
        self.counts["chunks_late"] += 1
        self._emit("chunk_arrival", status="late", id=res.request_id, inference_s=res.inference_s,
                   reason=f"ready after {res.inference_s:.3g} s wall, past its deadline",
                   request_t_s=self.request_time_s, obs_t_s=self.request_obs_time_s)

    def _arrive(self, res) -> None:
        self.inference_s.append(res.inference_s)
        info = {"id": res.request_id, "inference_s": res.inference_s, "request_t_s": self.request_time_s,
                "obs_t_s": self.request_obs_time_s}
        if res.error is not None:
            self.counts["chunks_rejected"] += 1
            self._emit("chunk_arrival", status="rejected", reason=f"policy error: {res.error}", **info)
            return
        actions, wrenches, problem = check_chunk(res.actions, res.wrenches)
        if actions is None:
            self.counts["chunks_rejected"] += 1
            self._emit("chunk_arrival", status="rejected", reason=problem, **info)
            return
        chunk = Chunk(res.request_id, self.request_obs_tick, actions, wrenches, self.k, self.request_obs_time_s)
        step = self._step_of(chunk)
        if self.config.splice_blend_steps and self._last_base is not None:
            chunk.actions = actions = blend_splice(actions, self._last_base, step, self.config.splice_blend_steps)
        for a in (actions, wrenches):
            if a is not None:
                a.setflags(write=False)     # handed to the corrector and the hook as is
        if step >= len(actions):
            self.counts["chunks_rejected"] += 1
            self._emit("chunk_arrival", status="rejected", reason=f"expired: arrived at step {step} of {len(actions)}",
                       **info)
            return
        self.chunk, self.residual = chunk, None  # a residual belongs to the chunk it corrected
        self.counts["chunks_applied"] += 1
        self.chunk_starts.append({"id": res.request_id, "t_s": self._now(), "request_t_s": info["request_t_s"],
                                  "start_step": step, "inference_s": res.inference_s})
        self._emit("chunk_arrival", status="applied", start_step=step, length=len(actions),
                   has_wrench=wrenches is not None, note=problem, **info)

    # ---- corrector ------------------------------------------------------------------------------
    def _correct(self) -> None:
        base, step = self._base()
        if base is None or not self.safety.wrench_ok(self.robot.time_s()):   # no chunk action or no fresh sample
            self.counts["corrector_skipped"] += 1
            return
        c = self.chunk
        applied, event = call_corrector(self.corrector, self.sensing.corrector_inputs(c.actions, c.wrenches, step),
                                        self.config.tau, self.safety)
        self.counts["corrector_calls"] += 1
        self.counts["corrector_errors"] += int("problem" in event)
        self.counts["gate_activations"] += event["kappa"]
        self.residual = Residual(c.id, step, applied)
        self._emit("corrector", chunk=c.id, step=step, **event)

    # ---- command hook ---------------------------------------------------------------------------
    def _call_hook(self, command, base, step) -> np.ndarray | None:
        c = self.chunk
        view = StepView(self.k, self._now(), self.obs if self.obs_tick == self.k else None,
                        -1 if c is None else c.id, step, None if c is None else c.actions,
                        None if c is None else c.wrenches, None if c is None else c.obs_time_s, base)
        out = self.hook.on_command(command, self.robot.status(), view)
        self.counts["hook_calls"] += 1
        out = checked_command(self.hook, out)
        self.counts["hook_replaced"] += int(out is not None)
        return out

    # ---- the clock ----------------------------------------------------------------------------
    def _now(self) -> float:
        """The loop clock, fixed for the tick: simulated seconds (tick / rate) or, on a realtime
        robot, its clock at the start of the tick."""
        if self.robot.realtime:
            if self._now_k != self.k:
                self._now_k, self._now_s = self.k, self.robot.time_s() - self._t0_robot
            return self._now_s
        return self.k / self.hz

    def _step_of(self, chunk: Chunk) -> int:
        """Chunk step for this tick: the time elapsed since the chunk's observation, in actions
        (whole ticks in simulation, the robot clock on hardware, where a tick can be late)."""
        if self.robot.realtime:
            return int(math.floor((self._now() - chunk.obs_time_s) * self.config.action_hz + 1e-9))
        return (self.k - chunk.obs_tick) // self.tick_of["action"]

    def _steps_at(self, chunk: Chunk, t_s: float) -> float:
        """Action periods from the chunk's observation to the sample at robot time t_s (counted in
        whole ticks in simulation: the sample ends tick k)."""
        if self.robot.realtime:
            return ((t_s - self._t0_robot) - chunk.obs_time_s) * self.config.action_hz
        return (self.k + 1 - chunk.obs_tick) / self.tick_of["action"]

    def _emit(self, kind: str, **fields) -> None:
        self.log.emit(kind, self._now(), **fields)

    # ---- end -------------------------------------------------------------------------------------
    def _drain(self) -> None:
        """A request still in flight at the end: wait for it (the policy is reused), until its
        deadline at most, and drop it; one still running then is abandoned to its thread."""
        w = self.worker
        if not w.pending:
            return
        if w.wait(self.timing.drain_wait_s(w, self.request_misses)):
            res = w.take()
            self.counts["chunks_discarded"] += 1
            self._emit("chunk_discarded", id=res.request_id, inference_s=res.inference_s)
            return
        if not self.request_misses:
            self._miss()
        self.abandoned = w.request_id
        self._emit("chunk_abandoned", id=w.request_id, wall_s=w.elapsed_s())

    def _take_leftover(self) -> None:
        """A call abandoned by an earlier rollout must return (within one more deadline) before
        the policy is reset and called again."""
        w = self.worker
        if w.pending and not w.wait(self.timing.deadline_s):
            raise PolicyHungError(f"the policy is still inside predict_chunk (request {w.request_id} of an earlier "
                                  f"rollout, {w.elapsed_s():.3g} s); it cannot be reset or called until it returns")
        if w.pending:
            w.take()
