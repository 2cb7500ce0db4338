"""Bad input to the policy server (issue 11): each bad message gets an {"error": ...} reply naming
what was wrong (the connection stays usable) or a clean close, and the server keeps serving the
others: malformed msgpack, wrong keys, shapes, dtypes, NaN, a forged array, an oversized message,
a wrong or missing API key, a client gone mid-request, 50 connections opened and dropped."""

import socket
import time
from contextlib import contextmanager

import numpy as np
import pytest
from test_serve import StepPolicy, serve
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect

from fawam.cli import main
from fawam.runtime import ConstantPolicy
from fawam.runtime.protocol import ProtocolError, packb, unpackb
from fawam.runtime.remote import RemotePolicy, RemotePolicyError
from fawam.serving.server import ObservationSpec, check_observation

SPEC = ObservationSpec(cameras=("wrist",), image_hw=(4, 5), wrench_window=60)


def good_obs(**change):
    obs = {"images": {"wrist": np.zeros((4, 5, 3), np.uint8)}, "wrench": np.zeros((60, 6), np.float32),
           "proprio": np.zeros(12, np.float32), "instruction": "erase the ink from the whiteboard"}
    return {**obs, **change}


class NaNPolicy:
    def predict_chunk(self, obs):
        return np.full((30, 6), np.nan), None


class RaisingPolicy:
    def predict_chunk(self, obs):
        raise ValueError("the instruction is not one this policy was trained on")


@pytest.fixture(scope="module")
def server():
    s = serve(lambda: ConstantPolicy(np.arange(6.0)), SPEC, max_message_bytes=64 << 10, api_key="s3cret",
              workers=2)
    yield s
    s.stop()


@contextmanager
def client(server, key="s3cret"):
    with connect(server.url, additional_headers={"Authorization": f"Api-Key {key}"}, open_timeout=5) as ws:
        assert unpackb(ws.recv(timeout=5))["policy"] == "test"
        yield ws


def ask(ws, message) -> dict:
    ws.send(message if isinstance(message, (bytes, str)) else packb(message))
    return unpackb(ws.recv(timeout=5))


def still_serves(server):
    with client(server) as ws:
        reply = ask(ws, {**good_obs(), "request_id": "check"})
    assert reply["request_id"] == "check" and np.array_equal(reply["actions"], np.tile(np.arange(6.0), (30, 1)))


def forged(arr_fields: dict) -> bytes:
    """An observation whose wrench is the raw msgpack-numpy map `arr_fields`."""
    return packb(good_obs(wrench=arr_fields))


BAD = {
    "not msgpack": (b"\xc1\xff\x00garbage", "not a msgpack message"),
    "a text frame": ("hello", "expected a binary msgpack frame"),
    "a list, not a map": (packb([1, 2, 3]), "must be a map"),
    "an unknown key": ({**good_obs(), "wrnch": 1}, "unknown observation key(s) ['wrnch']"),
    "a missing key": ({k: v for k, v in good_obs().items() if k != "proprio"}, "missing key(s) ['proprio']"),
    "no images": ({k: v for k, v in good_obs().items() if k != "images"}, "missing key(s) ['images']"),
    "a missing camera": (good_obs(images={"front": np.zeros((4, 5, 3), np.uint8)}), "missing camera(s) ['wrist']"),
    "a wrench of the wrong shape": (good_obs(wrench=np.zeros((59, 6), np.float32)), "shape [59, 6], expected [60, 6]"),
    "an int wrench": (good_obs(wrench=np.zeros((60, 6), np.int64)), "float32 or float64, got int64"),
    "a float16 wrench": (good_obs(wrench=np.zeros((60, 6), np.float16)), "float32 or float64, got float16"),
    "a list wrench": (good_obs(wrench=[[0.0] * 6] * 60), "must be a numpy array"),
    "a float image": (good_obs(images={"wrist": np.zeros((4, 5, 3), np.float32)}), "must be uint8 [4, 5, 3]"),
    "a NaN proprio": (good_obs(proprio=np.full(12, np.nan, np.float32)), "obs['proprio'] contains NaN"),
    "an inf wrench": (good_obs(wrench=np.full((60, 6), np.inf, np.float32)), "obs['wrench'] contains NaN or inf"),
    "a non-string instruction": (good_obs(instruction=3), "obs['instruction'] must be a string"),
    "a short array buffer": (forged({b"__ndarray__": True, b"data": b"\0" * 10, b"dtype": "<f4", b"shape": [60, 6]}),
                             "does not fill shape [60, 6]"),
    "an object dtype": (forged({b"__ndarray__": True, b"data": b"\0" * 8, b"dtype": "|O", b"shape": [1]}),
                        "refused"),
    "a nonsense dtype": (forged({b"__ndarray__": True, b"data": b"", b"dtype": "zz", b"shape": [0]}),
                         "not a numpy dtype"),
    "a bad reset seed": ({"reset": True, "seed": "seven"}, "reset seed must be an int"),
    "an unknown reset key": ({"reset": True, "sed": 1}, "unknown reset key(s) ['sed']"),
    "a float request id": ({**good_obs(), "request_id": 1.5}, "request_id must be an int or a string"),
}


def test_each_bad_message_gets_an_error_naming_it_and_the_connection_goes_on(server):
    with client(server) as ws:
        for name, (message, says) in BAD.items():
            reply = ask(ws, message)
            assert set(reply) == {"error", "request_id"} and says in reply["error"], (name, reply)
            assert np.array_equal(ask(ws, good_obs())["actions"][0], np.arange(6.0)), name   # same connection


@pytest.mark.parametrize("dtype", [np.float16, np.longdouble])
def test_a_wrench_is_float32_or_float64_as_the_error_says(dtype):
    for ok in (np.float32, np.float64):
        assert check_observation(good_obs(wrench=np.zeros((60, 6), ok)), SPEC)["wrench"].dtype == ok
    with pytest.raises(ValueError, match=f"obs\\['wrench'\\] must be float32 or float64, got {np.dtype(dtype)}"):
        check_observation(good_obs(wrench=np.zeros((60, 6), dtype)), SPEC)


def test_a_request_id_is_echoed_with_the_error_too(server):
    with client(server) as ws:
        assert ask(ws, {**good_obs(proprio=np.zeros(3, np.float32)), "request_id": 41})["request_id"] == 41


def test_the_protocol_refuses_to_pack_objects_and_unpacks_only_maps():
    with pytest.raises(ProtocolError):
        packb({"x": np.array([object()])})
    with pytest.raises(TypeError):
        packb({"x": {1, 2}})
    with pytest.raises(ProtocolError, match="must be a map"):
        unpackb(packb(3))


def test_an_oversized_message_closes_that_connection_and_the_server_serves_on(server):
    with client(server) as ws:
        ws.send(packb(good_obs(images={"wrist": np.zeros((200, 200, 3), np.uint8)})))    # 120 kB > 64 kB
        with pytest.raises(ConnectionClosed) as e:
            ws.recv(timeout=5)
    assert e.value.rcvd.code == 1009
    still_serves(server)


@pytest.mark.parametrize("key", [None, "wrong"])
def test_a_wrong_or_missing_key_is_refused_at_the_handshake(server, key):
    headers = None if key is None else {"Authorization": f"Api-Key {key}"}
    with pytest.raises(InvalidStatus) as e:
        connect(server.url, additional_headers=headers, open_timeout=5)
    assert e.value.response.status_code == 401
    with pytest.raises(ConnectionError, match="cannot reach"):
        RemotePolicy(server.url, api_key=key)
    with RemotePolicy(server.url, api_key="s3cret") as p:
        assert p.predict_chunk(good_obs())[0].shape == (30, 6)


def test_refusals_of_the_policy_reach_the_client_as_errors():
    for policy, says in ((NaNPolicy(), "bad chunk: actions contain NaN"), (RaisingPolicy(), "not one this policy")):
        s = serve(lambda p=policy: p, SPEC)
        try:
            with RemotePolicy(s.url) as p, pytest.raises(RemotePolicyError, match=says):
                p.predict_chunk(good_obs())
        finally:
            s.stop()


def test_a_scripted_policy_needs_a_reset_with_its_task_first():
    s = serve("scripted:noisy")
    try:
        with RemotePolicy(s.url) as p:
            with pytest.raises(RemotePolicyError, match="before its first request"):
                p.predict_chunk(good_obs())
            with pytest.raises(RemotePolicyError, match="reset with task in"):
                p.reset(seed=0)                        # no task named
            p.task = "pivot_box"
            p.reset(seed=0)
            assert p.predict_chunk(good_obs())[0].shape == (30, 6)
    finally:
        s.stop()


def test_a_client_gone_mid_request_and_50_dropped_connections_leave_the_server_serving(server):
    slow = serve(lambda: StepPolicy(np.zeros(6), sleep_s=0.3), ObservationSpec())
    try:
        with connect(slow.url, open_timeout=5) as ws:
            ws.recv(timeout=5)
            ws.send(packb({k: v for k, v in good_obs().items() if k != "images"}))
        # closed before the reply
        for i in range(50):
            if i % 2:                                              # a bare TCP connection, dropped
                socket.create_connection(("127.0.0.1", slow.port), timeout=5).close()
            else:                                                  # a handshake, dropped before the metadata
                with connect(slow.url, open_timeout=5):
                    pass
        with RemotePolicy(slow.url) as p:
            assert p.predict_chunk(good_obs())[0].shape == (30, 6)
        deadline = time.monotonic() + 5.0
        while slow.connections and time.monotonic() < deadline:
            time.sleep(0.05)
        assert slow.connections == 0
    finally:
        slow.stop()


def test_serving_on_a_port_in_use_is_one_line_naming_it_and_rc_2(capsys):
    with socket.socket() as taken:                       # a port of our own, on loopback only
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        assert main(["serve", "--policy", "scripted:noisy", "--host", "127.0.0.1", "--port", str(port)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("fawam serve: error: ") and err.count("\n") == 1, err
    assert f"127.0.0.1:{port} is already in use" in err and "--port 0" in err
