"""The policy server: any chunk policy behind openpi's websocket protocol (fawam.runtime.protocol).

    server = PolicyServer(new_policy, metadata, spec, port=0).start()   # a thread; server.port is bound
    ...                                                                  # clients: fawam.runtime.remote
    server.stop()
    PolicyServer(...).serve_forever()                                   # `fawam serve`: until Ctrl-C

`new_policy()` gives each connection its own policy (the K-frame memory and the sampler's seed are
one client's episode state); a `{"reset": True, "seed": s, "task": t}` message resets it. The
server imports no torch: whatever builds the policy does (fawam.serving.command).

Every request is checked before the policy sees it (`check_observation`), every chunk before it
is sent (the runtime's check_chunk): a bad message gets an {"error": ...} reply naming what was
wrong and the connection stays open; a message over `max_message_bytes` closes the connection
(code 1009, the websockets library's), a wrong or missing key refuses the handshake (HTTP 401).
Inference runs on a pool of `workers` threads (default 1: one model, one device, one call at a
time), so the event loop keeps answering other clients, pings and `GET /healthz` meanwhile; a
client gone mid-request costs its one call, whose reply is dropped. A reply's
server_timing.infer_ms is the policy call alone, from its start on an inference thread.
"""

from __future__ import annotations

import asyncio
import errno
import hmac
import inspect
import logging
import threading
import time
from collections.abc import Callable, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from http import HTTPStatus

import numpy as np
from websockets.asyncio.server import serve
from websockets.exceptions import ConnectionClosed

from fawam.runtime.policy import reset_policy, run_chunk
from fawam.runtime.protocol import ERROR_KEY, REQUEST_ID_KEY, RESET_KEY, ProtocolError, packb, unpackb
from fawam.runtime.safety import check_chunk

log = logging.getLogger("fawam.serving")
HEALTH_PATH = "/healthz"
DEFAULT_MAX_MESSAGE_BYTES = 4 << 20     # 4 MiB: three 224 x 224 RGB views are 0.45 MB
OBS_KEYS = ("images", "wrench", "proprio", "instruction", "task", REQUEST_ID_KEY)


@dataclass(frozen=True)
class ObservationSpec:
    """What a request must hold: cameras at image_hw (none when the policy reads no images),
    the filtered wrench window [wrench_window, 6], proprio [proprio_dim]."""
    cameras: tuple[str, ...] = ()
    image_hw: tuple[int, int] | None = None
    wrench_window: int = 60
    proprio_dim: int = 12


class AddressUnavailableError(ValueError):
    """The host:port to serve on cannot be bound (in use, not this machine's, unknown)."""


def _bind_error(host: str, port: int, e: OSError) -> AddressUnavailableError:
    if e.errno == errno.EADDRINUSE:
        return AddressUnavailableError(f"{host}:{port} is already in use (another server?); give another --port, "
                                       "or --port 0 for any free one")
    return AddressUnavailableError(f"cannot listen on {host}:{port}: {e.strerror or e}")


def _float_array(value, name: str, shape: tuple) -> np.ndarray:
    if not isinstance(value, np.ndarray):
        raise ValueError(f"obs[{name!r}] must be a numpy array {list(shape)}, got {type(value).__name__}")
    if value.dtype.kind != "f" or value.dtype.itemsize not in (4, 8):    # float16 resolves 0.03 N at 35 N
        raise ValueError(f"obs[{name!r}] must be float32 or float64, got {value.dtype}")
    if value.shape != shape:
        raise ValueError(f"obs[{name!r}] has shape {list(value.shape)}, expected {list(shape)}")
    if not np.all(np.isfinite(value)):
        raise ValueError(f"obs[{name!r}] contains NaN or inf")
    return value.copy()


def check_observation(obs: Mapping, spec: ObservationSpec) -> dict:
    """The observation of a request, checked against `spec`; a ValueError names the first problem."""
    unknown = sorted(set(obs) - set(OBS_KEYS))
    if unknown:
        raise ValueError(f"unknown observation key(s) {unknown}; valid: {list(OBS_KEYS)}")
    need = ["wrench", "proprio", "instruction"] + (["images"] if spec.cameras else [])
    missing = [k for k in need if k not in obs]
    if missing:
        raise ValueError(f"the observation is missing key(s) {missing}")
    out = {"wrench": _float_array(obs["wrench"], "wrench", (spec.wrench_window, 6)),
           "proprio": _float_array(obs["proprio"], "proprio", (spec.proprio_dim,))}
    for key in ("instruction", "task"):
        if key in obs and not isinstance(obs[key], str):
            raise ValueError(f"obs[{key!r}] must be a string, got {type(obs[key]).__name__}")
    out["instruction"] = obs["instruction"]
    if obs.get("task"):
        out["task"] = obs["task"]
    if spec.cameras:
        images = obs["images"]
        if not isinstance(images, Mapping):
            raise ValueError(f"obs['images'] must be a map camera -> uint8 [H, W, 3], got {type(images).__name__}")
        absent = [c for c in spec.cameras if c not in images]
        if absent:
            raise ValueError(f"obs['images'] is missing camera(s) {absent} (needs {list(spec.cameras)})")
        shape = (*spec.image_hw, 3)
        out["images"] = {}
        for c in spec.cameras:
            img = images[c]
            if not isinstance(img, np.ndarray) or img.dtype != np.uint8 or img.shape != shape:
                what = f"{img.dtype} {list(img.shape)}" if isinstance(img, np.ndarray) else type(img).__name__
                raise ValueError(f"obs['images'][{c!r}] must be uint8 {list(shape)}, got {what}")
            out["images"][c] = img.copy()
    return out


def _reset(policy, seed, task) -> None:
    """Reset with the episode's seed, and its task where the policy's reset takes one."""
    reset = getattr(policy, "reset", None)
    if task is not None and reset is not None and "task" in inspect.signature(reset).parameters:
        reset(seed=seed, task=task)
    else:
        reset_policy(policy, seed)


def _infer(policy, request_id, obs):
    """On an inference thread: the call timed from its start (infer_ms excludes the queue)."""
    return run_chunk(policy, request_id, obs, time.perf_counter())


class PolicyServer:
    def __init__(self, new_policy: Callable[[], object], metadata: dict, spec: ObservationSpec,
                 host: str = "127.0.0.1", port: int = 8000, api_key: str | None = None,
                 max_message_bytes: int = DEFAULT_MAX_MESSAGE_BYTES, workers: int = 1):
        if max_message_bytes < 1024 or workers < 1:
            raise ValueError(f"need max_message_bytes >= 1024 and workers >= 1, got {max_message_bytes}, {workers}")
        self.new_policy, self.spec = new_policy, spec
        self.metadata = {**metadata, "max_message_bytes": int(max_message_bytes)}
        self.host, self.port, self.api_key = host, int(port), api_key or None
        self.max_message_bytes, self.workers = int(max_message_bytes), int(workers)
        self.connections = 0                  # open now
        self._thread: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Future | None = None

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    # ---- running ---------------------------------------------------------------------------------
    def serve_forever(self) -> None:
        """Serve in this thread until interrupted (Ctrl-C)."""
        try:
            asyncio.run(self._main(None))
        except KeyboardInterrupt:
            log.info("interrupted: the server is closed")

    def start(self, timeout_s: float = 10.0) -> "PolicyServer":
        """Serve on a daemon thread; returns once the port is bound (self.port is the real one)."""
        ready, failed = threading.Event(), []

        def main():
            try:
                asyncio.run(self._main(ready))
            except BaseException as e:  # noqa: BLE001 - handed to start()
                failed.append(e)
                ready.set()

        self._thread = threading.Thread(target=main, name="fawam-serve", daemon=True)
        self._thread.start()
        if not ready.wait(timeout_s):
            raise TimeoutError(f"the policy server did not bind {self.host}:{self.port} in {timeout_s} s")
        if failed:
            raise failed[0]
        return self

    def stop(self, timeout_s: float = 10.0) -> None:
        """Close every connection (code 1001) and the listening socket; returns when done."""
        if self._loop is not None and self._stop is not None:
            self._loop.call_soon_threadsafe(lambda: self._stop.done() or self._stop.set_result(None))
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None

    async def _main(self, ready: threading.Event | None) -> None:
        self._loop, self._stop = asyncio.get_running_loop(), asyncio.get_running_loop().create_future()
        with ThreadPoolExecutor(self.workers, thread_name_prefix="fawam-infer") as pool:
            self._pool = pool
            try:
                server = await serve(self._handle, self.host, self.port, process_request=self._process_request,
                                     max_size=self.max_message_bytes, compression=None)
            except OSError as e:
                raise _bind_error(self.host, self.port, e) from None
            async with server:
                self.port = server.sockets[0].getsockname()[1]
                log.info("serving %s on %s (health: http://%s:%d%s)", self.metadata.get("policy"), self.url,
                         self.host, self.port, HEALTH_PATH)
                if ready is not None:
                    ready.set()
                await self._stop

    # ---- the handshake ---------------------------------------------------------------------------
    def _process_request(self, connection, request):
        """GET /healthz answers without a key; any other request must carry the key (if one is set)."""
        if request.path.split("?")[0] == HEALTH_PATH:
            return connection.respond(HTTPStatus.OK, "ok\n")
        if self.api_key is not None:
            given = request.headers.get("Authorization", "")
            if not hmac.compare_digest(given.encode(), f"Api-Key {self.api_key}".encode()):
                log.warning("refused a connection from %s: %s API key", connection.remote_address,
                            "wrong" if given else "no")
                return connection.respond(HTTPStatus.UNAUTHORIZED, "a valid 'Authorization: Api-Key <key>' "
                                                                   "header is required\n")
        return None

    # ---- one connection --------------------------------------------------------------------------
    async def _run(self, fn, *args):
        return await self._loop.run_in_executor(self._pool, fn, *args)

    async def _handle(self, ws) -> None:
        self.connections += 1
        policy = None
        try:
            policy = await self._run(self.new_policy)
            await ws.send(packb(self.metadata))
            async for message in ws:
                await ws.send(packb(await self._answer(policy, message)))
        except ConnectionClosed:
            pass                                   # the client left (mid-request too): nothing to answer
        except Exception:  # noqa: BLE001 - one connection's failure never stops the server
            log.exception("connection %s failed", ws.remote_address)
            await ws.close(1011, "internal server error")
        finally:
            self.connections -= 1
            close = getattr(policy, "close", None)      # a scripted session's env
            if close is not None:
                await self._run(close)

    async def _answer(self, policy, message) -> dict:
        rid = None
        try:
            msg = unpackb(message)
            rid = msg.get(REQUEST_ID_KEY)
            if rid is not None and (isinstance(rid, bool) or not isinstance(rid, (int, str))):
                rid = None
                raise ValueError("request_id must be an int or a string")
            if msg.get(RESET_KEY):
                return await self._reset(policy, msg, rid)
            obs = check_observation(msg, self.spec)
        except (ProtocolError, ValueError) as e:
            return {ERROR_KEY: str(e), REQUEST_ID_KEY: rid}
        res = await self._run(_infer, policy, rid, obs)
        if res.error is not None:
            return {ERROR_KEY: f"the policy refused the observation: {res.error}", REQUEST_ID_KEY: rid}
        actions, wrenches, problem = check_chunk(res.actions, res.wrenches)
        if actions is None:
            return {ERROR_KEY: f"the policy returned a bad chunk: {problem}", REQUEST_ID_KEY: rid}
        return {"actions": actions, "wrenches": wrenches, "server_timing": {"infer_ms": 1e3 * res.inference_s},
                REQUEST_ID_KEY: rid}

    async def _reset(self, policy, msg: dict, rid) -> dict:
        unknown = sorted(set(msg) - {RESET_KEY, "seed", "task", REQUEST_ID_KEY})
        seed, task = msg.get("seed"), msg.get("task")
        if unknown:
            raise ValueError(f"unknown reset key(s) {unknown}; valid: reset, seed, task, request_id")
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int)):
            raise ValueError(f"reset seed must be an int or None, got {seed!r}")
        if task is not None and not isinstance(task, str):
            raise ValueError(f"reset task must be a string, got {task!r}")
        try:
            await self._run(_reset, policy, seed, task)
        except Exception as e:  # noqa: BLE001 - a refused reset is the client's answer
            return {ERROR_KEY: f"reset failed: {type(e).__name__}: {e}", REQUEST_ID_KEY: rid}
        return {RESET_KEY: True, "seed": seed, REQUEST_ID_KEY: rid}
