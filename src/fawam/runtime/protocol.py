"""The wire format of a policy server (fawam.serving) and its robot-side client (fawam.runtime.remote):
openpi's websocket protocol, so openpi's published `openpi-client` talks to a FAWAM server unchanged.

    connect       ws://host:port, header `Authorization: Api-Key <key>` if the server has a key;
                  the server's first message is its metadata (a map: fawam.serving.metadata)
    request       an observation map: images {camera: uint8 [H, W, 3]} (where the policy reads
                  images), wrench [W, 6] (filtered, tared, N / N m), proprio [12], instruction
                  (str), optional task (str) and request_id (int or str, echoed in the reply)
    reply         {"actions": [T, 6], "wrenches": [T, 6] or None, "server_timing": {"infer_ms"},
                  "request_id"}; or {"error": "<what was wrong>", "request_id"} on a refused request
    reset         {"reset": True, "seed": s, "task": t (optional)} starts an episode of the
                  connection's policy; replied {"reset": True, "seed": s, "request_id"}

Every message is one binary frame of msgpack, numpy arrays as openpi's msgpack_numpy packs them
(a map {b"__ndarray__": True, b"data": bytes, b"dtype": "<f4", b"shape": [..]}; numpy scalars as
{b"__npgeneric__": True, b"data": value, b"dtype": ..}). Never pickle: object, void and complex
dtypes are refused both ways, and an array whose bytes do not fill its shape is a ProtocolError.
"""

from __future__ import annotations

import msgpack
import numpy as np

REFUSED_DTYPE_KINDS = ("O", "V", "c")       # object, void (structured), complex: as openpi refuses them
RESET_KEY = "reset"
ERROR_KEY = "error"
REQUEST_ID_KEY = "request_id"


class ProtocolError(ValueError):
    """A message that is not msgpack-numpy of the agreed shape."""


def _pack_array(obj):
    if isinstance(obj, (np.ndarray, np.generic)) and obj.dtype.kind in REFUSED_DTYPE_KINDS:
        raise ProtocolError(f"unsupported dtype {obj.dtype} (no object, structured or complex arrays)")
    if isinstance(obj, np.ndarray):
        return {b"__ndarray__": True, b"data": np.ascontiguousarray(obj).tobytes(), b"dtype": obj.dtype.str,
                b"shape": list(obj.shape)}
    if isinstance(obj, np.generic):
        return {b"__npgeneric__": True, b"data": obj.item(), b"dtype": obj.dtype.str}
    raise TypeError(f"cannot send a {type(obj).__name__} (msgpack maps, lists, numbers, strings, numpy arrays)")


def _dtype(spec) -> np.dtype:
    try:
        dt = np.dtype(spec.decode() if isinstance(spec, bytes) else spec)
    except (TypeError, ValueError) as e:
        raise ProtocolError(f"array dtype {spec!r} is not a numpy dtype") from e
    if dt.kind in REFUSED_DTYPE_KINDS:
        raise ProtocolError(f"array dtype {dt} is refused (no object, structured or complex arrays)")
    return dt


def _unpack_array(obj: dict):
    if b"__ndarray__" in obj:
        try:
            data, shape = obj[b"data"], tuple(int(n) for n in obj[b"shape"])
            dt = _dtype(obj[b"dtype"])
        except (KeyError, TypeError, ValueError) as e:
            raise ProtocolError(f"malformed array: {e}") from e
        if not isinstance(data, bytes) or any(n < 0 for n in shape) \
                or len(data) != dt.itemsize * int(np.prod(shape, dtype=np.int64)):
            raise ProtocolError(f"array data ({len(data) if isinstance(data, bytes) else type(data).__name__} "
                                f"bytes) does not fill shape {list(shape)} of {dt}")
        return np.frombuffer(data, dtype=dt).reshape(shape)
    if b"__npgeneric__" in obj:
        try:
            return _dtype(obj[b"dtype"]).type(obj[b"data"])
        except (KeyError, TypeError, ValueError, OverflowError) as e:
            raise ProtocolError(f"malformed numpy scalar: {e}") from e
    return obj


def packb(obj) -> bytes:
    """One message: msgpack with numpy arrays as openpi's msgpack_numpy writes them."""
    return msgpack.packb(obj, default=_pack_array, use_bin_type=True)


def unpackb(data) -> dict:
    """One message back to Python; a ProtocolError for anything but a msgpack-numpy map."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise ProtocolError(f"expected a binary msgpack frame, got a {type(data).__name__} frame")
    try:
        obj = msgpack.unpackb(data, object_hook=_unpack_array, raw=False, strict_map_key=True)
    except ProtocolError:
        raise
    except Exception as e:  # noqa: BLE001 - msgpack raises several types for bad bytes
        raise ProtocolError(f"not a msgpack message: {type(e).__name__}: {e or 'invalid bytes'}") from e
    if not isinstance(obj, dict):
        raise ProtocolError(f"a message must be a map, got {type(obj).__name__}")
    return obj
