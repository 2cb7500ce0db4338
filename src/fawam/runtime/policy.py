"""Chunk policies as the runtime sees them, and the worker that runs them off the control loop.

    actions, wrenches = policy.predict_chunk(obs)   # [T, 6] target wrist poses at 30 Hz (absolute,
                                                    # world frame), [T, 6] predicted wrench or None
    policy.reset(seed=...)                          # optional: a new episode

`FawamPolicy` (fawam.policies) fits as is. `ChunkWorker` runs one request at a time on a worker
thread, so the loop keeps commanding while a chunk is inferred; it measures each inference as
the wall time from submission to the result being ready (queueing included: what the robot waits),
and never blocks on a policy that does not return (the loop's chunk deadline decides when a
chunk is missing: fawam.runtime.timing).
`run_chunk` is the one call of a policy (the worker's, and the policy server's: fawam.serving).
`ConstantPolicy` and `ReplayPolicy` are trivial policies for tests, benchmarks and baselines.
"""

from __future__ import annotations

import inspect
import queue
import threading
import time
import weakref
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class ChunkPolicy(Protocol):
    def predict_chunk(self, obs) -> tuple[np.ndarray, np.ndarray | None]:
        ...


def reset_policy(policy, seed: int | None) -> None:
    """Call `policy.reset(seed=seed)` (or `reset()`) if the policy has one."""
    reset = getattr(policy, "reset", None)
    if reset is None:
        return
    try:
        takes_seed = "seed" in inspect.signature(reset).parameters
    except (TypeError, ValueError):
        takes_seed = False
    reset(seed=seed) if takes_seed else reset()


@dataclass
class ChunkResult:
    request_id: int
    actions: Any                 # as returned, unchecked (the loop checks it)
    wrenches: Any
    error: str | None            # the exception, if predict_chunk raised or returned no pair
    inference_s: float           # wall seconds from submission to the result being ready


def _serve(requests: queue.SimpleQueue, policy) -> None:
    while (item := requests.get()) is not None:
        future, request_id, obs, t_submit = item
        future.set_result(run_chunk(policy, request_id, obs, t_submit))


def run_chunk(policy, request_id, obs, t_submit: float) -> ChunkResult:
    """The one place a chunk policy is called: the inference worker here, the policy server
    (fawam.serving) for each request. Any exception is the result's error, never raised."""
    actions = wrenches = error = None
    try:
        out = policy.predict_chunk(obs)
        try:
            actions, wrenches = out
        except (TypeError, ValueError):
            error = f"predict_chunk must return (actions, wrenches), got {type(out).__name__}"
    except Exception as e:  # noqa: BLE001 - any policy failure is a missing chunk, not a crash
        error = f"{type(e).__name__}: {e}"
    return ChunkResult(request_id, actions, wrenches, error, time.perf_counter() - t_submit)


def snapshot(obs):
    """A deep copy of an observation for the worker thread (robots may reuse buffers)."""
    if isinstance(obs, dict):
        return {k: snapshot(v) for k, v in obs.items()}
    if isinstance(obs, np.ndarray):
        return obs.copy()
    return obs


class PolicyHungError(RuntimeError):
    """The policy is still inside a predict_chunk call that missed its deadline."""


class ChunkWorker:
    """One in-flight `predict_chunk` call on a daemon worker thread.

    Nothing here waits on the policy without a bound: `wait` takes a timeout and `close` returns
    at once. A call that never returns cannot be stopped, though: Python cannot kill a thread.
    It stays blocked inside the policy, keeping whatever the call holds (memory, a GPU stream),
    until predict_chunk returns; being a daemon it does not keep the process from exiting. The
    policy is mid-call meanwhile, so `submit` refuses a second request until the first is taken.
    A model that hangs inside native code *holding the GIL* stalls every thread, the control
    loop's included; only running the policy in a separate process guards against that.
    """

    def __init__(self, policy):
        self.policy = policy
        self._requests: queue.SimpleQueue = queue.SimpleQueue()
        self._thread: threading.Thread | None = None
        self._future: Future | None = None
        self._t_submit = 0.0
        self.request_id = -1

    @property
    def pending(self) -> bool:
        return self._future is not None

    def submit(self, request_id: int, obs) -> None:
        if self._future is not None:
            raise RuntimeError("ChunkWorker: a request is already in flight")
        if self._thread is None:  # the thread holds the queue and the policy, not the worker
            self._thread = threading.Thread(target=_serve, args=(self._requests, self.policy), name="fawam-chunk",
                                            daemon=True)
            self._thread.start()
            weakref.finalize(self, self._requests.put, None)   # a worker never closed still ends its thread
        self.request_id = request_id
        self._t_submit = time.perf_counter()
        self._future = Future()
        self._requests.put((self._future, request_id, obs, self._t_submit))

    def elapsed_s(self) -> float:
        return time.perf_counter() - self._t_submit

    def done(self) -> bool:
        return self._future is not None and self._future.done()

    def wait(self, timeout_s: float) -> bool:
        """Wait at most `timeout_s` for the call in flight; whether it is done."""
        if self._future is None:
            return False
        try:
            self._future.result(timeout=max(0.0, timeout_s))
        except TimeoutError:
            return False
        return True

    def peek(self) -> ChunkResult:
        return self._future.result(timeout=0)

    def take(self) -> ChunkResult:
        res = self._future.result(timeout=0)
        self._future = None
        return res

    def close(self) -> None:
        """Let the thread end; at once if it is idle, after its call returns if one is in flight."""
        if self._thread is None:
            return
        self._requests.put(None)
        if not self.pending or self.done():
            self._thread.join(timeout=1.0)
        self._thread, self._requests = None, queue.SimpleQueue()   # a later submit starts afresh


class ConstantPolicy:
    """Every chunk holds one pose. # actions [T, 6]"""

    def __init__(self, pose, chunk_len: int = 30, wrench=None):
        self.pose = np.asarray(pose, dtype=np.float64)
        self.chunk_len = int(chunk_len)
        self.wrench = None if wrench is None else np.asarray(wrench, dtype=np.float64)
        self.calls = 0

    def reset(self, seed: int | None = None) -> None:
        self.calls = 0

    def predict_chunk(self, obs):
        self.calls += 1
        a = np.tile(self.pose, (self.chunk_len, 1))
        return a, None if self.wrench is None else np.tile(self.wrench, (self.chunk_len, 1))


class ReplayPolicy:
    """Plays back a recorded 30 Hz plan, one chunk per call: call k returns steps
    [k * stride, k * stride + T) (the last step repeated past the end). With `stride = T` and
    one call per chunk period it replays the plan in real time, whatever the observation."""

    def __init__(self, actions, wrenches=None, chunk_len: int = 30, stride: int | None = None):
        self.actions = np.asarray(actions, dtype=np.float64)        # [N, 6]
        self.wrenches = None if wrenches is None else np.asarray(wrenches, dtype=np.float64)
        self.chunk_len = int(chunk_len)
        self.stride = int(stride or chunk_len)
        self.calls = 0
        self._lock = threading.Lock()

    def reset(self, seed: int | None = None) -> None:
        self.calls = 0

    def predict_chunk(self, obs):
        with self._lock:
            k, self.calls = self.calls, self.calls + 1
        idx = np.minimum(np.arange(k * self.stride, k * self.stride + self.chunk_len), len(self.actions) - 1)
        return self.actions[idx].copy(), None if self.wrenches is None else self.wrenches[idx].copy()
