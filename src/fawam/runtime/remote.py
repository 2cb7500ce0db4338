"""The robot side of a policy server (fawam.serving): a chunk policy that asks the server.

    policy = RemotePolicy("ws://gpu-box:8000", api_key=key, task="peel_cucumber")
    policy.metadata                     # what the server sent on connect (chunk_len, cameras, ...)
    with ControlLoop(robot, policy, corrector) as loop:    # filter, corrector, safety: here
        loop.run(seed=seed)             # reset -> {"reset": True, "seed": seed, "task": task}

It imports no torch (nor anything that does): a small process next to the robot runs the 120 Hz
loop, the server the model. Each `predict_chunk` sends the observation with a fresh request id and
waits at most `timeout_s` for the reply carrying that id (a late reply to an earlier request is
dropped when it comes). Nothing here holds the robot itself: a refused request raises
RemotePolicyError, a late one TimeoutError, a lost server ConnectionError, and the loop (which
calls the policy on its worker thread) treats each as a missing chunk: the safety layer holds the
robot, the event log names the reason, the chunk deadline bounds the wait. The next request
reconnects; the new connection's policy state is fresh, so the episode's last reset is sent again
first (a FawamPolicy forgets its memory frames then: logged as a warning).
"""

from __future__ import annotations

import itertools
import logging
import time
from contextlib import ExitStack

import numpy as np
from websockets.exceptions import ConnectionClosed, InvalidHandshake, InvalidURI
from websockets.sync.client import connect

from fawam.runtime.protocol import ERROR_KEY, REQUEST_ID_KEY, RESET_KEY, ProtocolError, packb, unpackb

log = logging.getLogger("fawam.runtime.remote")


class RemotePolicyError(RuntimeError):
    """The server refused a request (its {"error": ...} reply)."""


class RemotePolicy:
    def __init__(self, url: str, api_key: str | None = None, task: str | None = None, timeout_s: float = 10.0,
                 connect_timeout_s: float = 5.0, max_message_bytes: int | None = 16 << 20):
        if not url.startswith(("ws://", "wss://")):
            raise ValueError(f"a policy server URL is ws://host:port or wss://host:port, got {url!r}")
        if not (timeout_s > 0 and connect_timeout_s > 0):
            raise ValueError(f"timeouts must be positive, got {timeout_s}, {connect_timeout_s}")
        self.url, self.api_key, self.task = url, api_key, task
        self.timeout_s, self.connect_timeout_s, self.max_message_bytes = timeout_s, connect_timeout_s, max_message_bytes
        self._ids = itertools.count()
        self._ws = None
        self._reset_msg: dict | None = None
        self.reconnects = 0
        self.metadata = self._connect()

    # ---- the connection ---------------------------------------------------------------------------
    def _connect(self) -> dict:
        headers = {"Authorization": f"Api-Key {self.api_key}"} if self.api_key else None
        stack = ExitStack()           # the connection as the context manager websockets wants it
        try:
            ws = stack.enter_context(connect(self.url, additional_headers=headers, open_timeout=self.connect_timeout_s,
                                             max_size=self.max_message_bytes, compression=None, close_timeout=1.0))
        except (OSError, InvalidHandshake, InvalidURI, TimeoutError) as e:
            raise ConnectionError(f"cannot reach the policy server at {self.url}: {type(e).__name__}: {e}") from e
        try:
            meta = unpackb(ws.recv(timeout=self.connect_timeout_s))
        except (ConnectionClosed, TimeoutError, ProtocolError) as e:
            stack.close()
            raise ConnectionError(f"the policy server at {self.url} sent no metadata: {e}") from e
        self._ws, self._stack = ws, stack
        return meta

    def _ensure_connected(self) -> None:
        if self._ws is not None:
            return
        self.metadata = self._connect()
        self.reconnects += 1
        if self._reset_msg is not None:
            log.warning("reconnected to %s: the server's policy state is new; the episode's reset is sent again",
                        self.url)
            self._exchange(dict(self._reset_msg))

    def _drop(self, why: Exception) -> ConnectionError:
        self.close()
        return ConnectionError(f"the policy server at {self.url} is gone: {type(why).__name__}: {why}")

    def _exchange(self, msg: dict) -> dict:
        """Send `msg` with a new request id; the reply with that id (earlier ones are dropped)."""
        rid = next(self._ids)
        msg[REQUEST_ID_KEY] = rid
        deadline = time.monotonic() + self.timeout_s
        try:
            self._ws.send(packb(msg))
            while True:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError
                reply = unpackb(self._ws.recv(timeout=left))
                if reply.get(REQUEST_ID_KEY) == rid:
                    break
                log.info("dropped a late reply to request %s", reply.get(REQUEST_ID_KEY))
        except TimeoutError as e:    # the connection stays: the late reply is dropped when it comes
            raise TimeoutError(f"no reply from {self.url} to request {rid} within {self.timeout_s:g} s") from e
        except (ConnectionClosed, OSError) as e:
            raise self._drop(e) from e
        if ERROR_KEY in reply:
            raise RemotePolicyError(f"the policy server refused request {rid}: {reply[ERROR_KEY]}")
        return reply

    # ---- the chunk-policy interface ------------------------------------------------------------------
    def reset(self, seed: int | None = None) -> None:
        """Start an episode on the server (its policy state for this connection)."""
        self._reset_msg = {RESET_KEY: True, "seed": None if seed is None else int(seed), "task": self.task}
        self._ensure_connected()
        self._exchange(dict(self._reset_msg))

    def predict_chunk(self, obs) -> tuple[np.ndarray, np.ndarray | None]:
        self._ensure_connected()
        msg = {k: obs[k] for k in ("images", "wrench", "proprio", "instruction", "task") if k in obs}
        reply = self._exchange(msg)
        if "actions" not in reply:
            raise RemotePolicyError(f"the policy server's reply has no actions (keys {sorted(reply)})")
        wrenches = reply.get("wrenches")
        return np.asarray(reply["actions"], dtype=np.float64), \
            None if wrenches is None else np.asarray(wrenches, dtype=np.float64)

    def close(self) -> None:
        if self._ws is not None:
            self._ws = None
            self._stack.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
