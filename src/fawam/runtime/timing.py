"""When the chunk in flight arrives, and when it is missing (SPEC 6): the loop's three clocks.

Time of inference, three modes:
  * realtime robot (`robot.realtime`): wall-clock; a chunk applies at the first tick after it is ready.
  * simulated, `latency_aware=False` ("ideal"): inference is free in simulated time; the loop waits
    for the chunk and applies it in the tick it was requested (step 0).
  * simulated, `latency_aware=True`: simulated time advances by the measured inference time L
    before the chunk applies. The sim keeps ticking while the worker runs (executing the previous
    chunk or holding), but never runs more simulated than wall seconds ahead of the request while
    L is still unknown, so the chunk applies exactly at the first tick k with
    (k - k_request) / 120 >= L, spliced at step (k - k_obs) // 4.

Deadlines (RuntimeConfig.deadline_s). A chunk not arrived `deadline_s` after its request is
missing, and so on at every further `deadline_s` while the call runs on: the m-th miss of a
request falls at m * deadline_s. The clock is the loop's (robot seconds; simulated seconds in
latency-aware mode, which the loop never lets run ahead of the wall clock while a call is in
flight) except in the ideal mode, where simulated time stands still while the loop waits: there
the deadline is `ideal_deadline_s` of wall time, and the loop waits only when a chunk is due (the
request's tick, then each tick past the next request time), never past the next deadline. So a
hung policy costs at most `max_missed_deadlines` deadlines, in every mode.

At the end of a rollout the loop waits for a call in flight until its first deadline at most
(`drain_wait_s`); one that has missed a deadline is not waited for at all.
"""

from __future__ import annotations

from fawam.runtime.config import RuntimeConfig
from fawam.runtime.policy import ChunkWorker


class ChunkTiming:
    """The verdict on the call in flight, tick by tick, in one of the three modes."""

    def __init__(self, config: RuntimeConfig, realtime: bool):
        self.mode = "realtime" if realtime else "latency_aware" if config.latency_aware else "ideal"
        self.clock = "wall" if self.mode == "ideal" else "loop"
        self.deadline_s = config.ideal_deadline_s if self.mode == "ideal" else config.deadline_s

    def poll(self, worker: ChunkWorker, since_request_s: float, due: bool, missed: int) -> str | None:
        """The verdict this tick: "arrived" (take it), "missed" (deadline number `missed` + 1 has
        passed) or None (not yet). `since_request_s`: loop seconds since the request; `due`: a
        chunk is due this tick (the ideal mode waits for it then, up to the next deadline)."""
        next_deadline_s = (missed + 1) * self.deadline_s
        if self.mode == "ideal":
            if due:
                worker.wait(next_deadline_s - worker.elapsed_s())
            since_request_s = worker.elapsed_s()
            arrived = worker.done()
        elif self.mode == "realtime":
            arrived = worker.done()
        else:
            arrived = self._arrived_in_sim_time(worker, since_request_s)
        if arrived:
            return "arrived"
        return "missed" if since_request_s >= next_deadline_s - 1e-9 else None

    @staticmethod
    def _arrived_in_sim_time(worker: ChunkWorker, dt_sim: float) -> bool:
        """Latency-aware: the result is ready and its inference time L <= dt_sim; while L is
        unknown, wait until the wall clock has caught up with the simulated time (a tick at most)."""
        while not worker.done():
            elapsed = worker.elapsed_s()
            if elapsed > dt_sim:
                return False          # L > elapsed > dt_sim: not arrived yet in simulated time
            worker.wait(dt_sim - elapsed + 1e-4)
        return worker.peek().inference_s <= dt_sim

    def drain_wait_s(self, worker: ChunkWorker, missed: int) -> float:
        """Wall seconds the end of a rollout may wait for the call in flight."""
        return 0.0 if missed else max(0.0, self.deadline_s - worker.elapsed_s())
