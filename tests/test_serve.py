"""`fawam serve` and its robot-side client over loopback (issue 11): the same chunk for the same
observation and seed in process and over the network, one policy state per connection, the
metadata on connect, /healthz, openpi's own client unchanged, `fawam eval --remote` with the
in-process outcomes, a torch-free robot side, and the robot held when the server is late or gone.
Bad input: test_bad_inputs_serve.py."""

import json
import os
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from test_eval import TIMING, _cmd
from test_policy import make_obs, make_policy, save_policy

from fawam.cli import build_parser, options
from fawam.eval.run import run_eval
from fawam.policies.fawam_policy import FawamPolicy
from fawam.runtime import ConstantPolicy, ControlLoop, RuntimeConfig
from fawam.runtime.remote import RemotePolicy
from fawam.serving.command import ServeCommand, build
from fawam.serving.server import ObservationSpec, PolicyServer
from fawam.sim import make_env
from fawam.sim.robot_io import SimRobot

SRC = Path(__file__).resolve().parents[1] / "src"


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    """A tiny untrained FawamPolicy with two memory frames: its chunks depend on the history."""
    return save_policy(make_policy(memory_frames=2), tmp_path_factory.mktemp("ckpt") / "policy")


def serve(spec_or_factory, spec=None, suite_version="v1", **kw) -> PolicyServer:
    """A server on a free loopback port, on a thread: a policy spec (a scripted one planning on
    `suite_version`), or (factory, ObservationSpec)."""
    if isinstance(spec_or_factory, str):
        new, meta, spec = build(spec_or_factory, suite_version)
    else:
        new, meta = spec_or_factory, {"policy": "test"}
    return PolicyServer(new, meta, spec or ObservationSpec(), port=0, **kw).start()


@pytest.fixture(scope="module")
def tiny_server(checkpoint):
    server = serve(str(checkpoint))
    yield server
    server.stop()


@pytest.fixture(scope="module")
def env():
    e = make_env("erase_whiteboard", render=False)
    yield e
    e.close()


def test_the_same_observations_and_seed_give_the_same_chunks_in_process_and_over_the_network(checkpoint, tiny_server):
    local = FawamPolicy.from_pretrained(checkpoint)
    observations = [make_obs(seed=i) for i in range(3)]
    local.reset(seed=7)
    expected = [local.predict_chunk(o) for o in observations]
    with RemotePolicy(tiny_server.url) as a, RemotePolicy(tiny_server.url) as b:
        a.reset(seed=7)
        b.reset(seed=7)
        got_a, got_b = [], []
        for o in observations:               # interleaved: each connection keeps its own memory frames
            got_a.append(a.predict_chunk(o))
            got_b.append(b.predict_chunk(o))
            got_b.append(b.predict_chunk(o))  # b's history now differs from a's
    for (ea, ew), (ga, gw) in zip(expected, got_a):
        assert ga.dtype == np.float64 and np.array_equal(ea, ga) and np.array_equal(ew, gw)
    assert np.array_equal(got_b[0][0], expected[0][0])           # same first observation, same seed
    assert not np.array_equal(got_b[1][0], got_a[1][0])          # another history, another chunk
    with RemotePolicy(tiny_server.url) as c:                     # a reset starts the episode again
        c.reset(seed=7)
        c.predict_chunk(observations[1])
        c.reset(seed=7)
        assert np.array_equal(c.predict_chunk(observations[0])[0], expected[0][0])


def test_metadata_on_connect_healthz_and_the_command_line(checkpoint, tiny_server):
    with RemotePolicy(tiny_server.url) as p:
        m = p.metadata
    assert m["policy"] == str(checkpoint) and m["action_dim"] == 6 and m["chunk_len"] == 8
    assert m["rates_hz"] == {"wrench": 120.0, "obs": 30.0, "action": 30.0, "chunk": 1.0, "control": 30.0}
    assert m["cameras"] == ["wrist", "front", "top"] and m["image_size"] == [128, 96]
    assert m["instructions"] == {"erase_whiteboard": "erase the ink from the whiteboard"}
    assert set(m["model_id"]) == {"autoencoder", "video", "action"} and "git_commit" in m
    assert m["predicts_wrench"] is True and m["max_message_bytes"] == 4 << 20
    with urllib.request.urlopen(f"http://127.0.0.1:{tiny_server.port}/healthz", timeout=5) as r:
        assert r.status == 200 and r.read() == b"ok\n"
    args = build_parser().parse_args(["serve", "--policy", "scripted:noisy", "--port", "0", "--api-key-file", "k"])
    cmd = options(ServeCommand, args)
    assert cmd == ServeCommand(policy="scripted:noisy", port=0, api_key_file="k") and cmd.host == "127.0.0.1"


@pytest.mark.filterwarnings("ignore:connect\\(\\) must be used as a context manager:DeprecationWarning")
def test_openpis_published_client_talks_to_the_server_unchanged(checkpoint, tiny_server):
    openpi = pytest.importorskip("openpi_client.websocket_client_policy",
                                 reason="openpi-client is not installed (pip install --no-deps openpi-client)")
    local = FawamPolicy.from_pretrained(checkpoint)
    local.reset()
    obs = make_obs()
    client = openpi.WebsocketClientPolicy(host="127.0.0.1", port=tiny_server.port)
    assert client.get_server_metadata()["chunk_len"] == 8
    out = client.infer(obs)
    actions, wrenches = local.predict_chunk(obs)
    assert np.array_equal(out["actions"], actions) and np.array_equal(out["wrenches"], wrenches)
    assert out["server_timing"]["infer_ms"] > 0
    assert "error" in client.infer({"wrench": obs["wrench"]})


def test_a_scripted_policy_over_the_network_drives_the_loop_exactly_as_in_process(env):
    from fawam.policies.load import load_policy

    server = serve("scripted:noisy")
    try:
        cfg = RuntimeConfig(record_trace=True)
        with ControlLoop(SimRobot(env), load_policy("scripted:noisy", env), config=cfg) as loop:
            here = loop.run(seed=1_000_003, duration_s=3.0)
        with RemotePolicy(server.url, task="erase_whiteboard") as remote, \
                ControlLoop(SimRobot(env), remote, config=cfg) as loop:
            there = loop.run(seed=1_000_003, duration_s=3.0)
    finally:
        server.stop()
    assert here.summary["chunks"]["applied"] == there.summary["chunks"]["applied"] == 3
    assert np.array_equal(here.trace["command"], there.trace["command"])


def test_eval_remote_gives_the_in_process_outcomes_on_the_same_seeds(tmp_path, monkeypatch):
    import fawam.eval.config as eval_config

    reads = []
    real = eval_config.remote_metadata
    monkeypatch.setattr(eval_config, "remote_metadata", lambda url: reads.append(url) or real(url))
    server = serve("scripted:privileged", suite_version="v0")        # _cmd evaluates on v0
    try:
        remote = run_eval(_cmd(tmp_path / "remote", policy=None, remote=server.url))
    finally:
        server.stop()
    assert reads == [server.url]       # one connection reads the suite and the model id before the episodes
    here = run_eval(_cmd(tmp_path / "here"))
    strip = lambda info: [{k: v for k, v in r.items() if k not in (*TIMING, "config_id")}  # noqa: E731
                          for r in info["episodes"]]
    assert strip(remote) == strip(here) and len(strip(here)) == 4
    assert remote["checkpoint_ids"] == here["checkpoint_ids"] and remote["config"]["remote"] == server.url
    assert "remote" not in here["config"]


def test_eval_remote_refuses_a_server_of_another_suite(tmp_path):
    # A scripted server plans with its suite's robot (v1's expert force gain is not v0's): its
    # chunks on a v0 robot would be another policy's, so eval names the mismatch before any episode.
    server = serve("scripted:privileged", suite_version="v1")
    try:
        with RemotePolicy(server.url) as remote:
            assert remote.metadata["suite_version"] == "v1"
        with pytest.raises(ValueError, match="serves suite v1; evaluating it on v0 needs --other-suite"):
            run_eval(_cmd(tmp_path / "remote", policy=None, remote=server.url))
        assert not (tmp_path / "remote").exists()
    finally:
        server.stop()


CLIENT = """
import json, sys
from fawam.runtime import ControlLoop
from fawam.runtime.remote import RemotePolicy
from fawam.sim import make_env
from fawam.sim.robot_io import SimRobot
env = make_env("pivot_box", render=False)
with RemotePolicy(sys.argv[1], task="pivot_box") as policy, ControlLoop(SimRobot(env), policy) as loop:
    s = loop.run(seed=1_000_000, duration_s=2.0).summary
print(json.dumps({"torch": "torch" in sys.modules, "applied": s["chunks"]["applied"]}))
"""


def test_the_robot_side_runs_an_episode_without_importing_torch():
    server = serve("scripted:privileged")
    try:
        env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(SRC), os.environ.get("PYTHONPATH", "")])}
        out = subprocess.run([sys.executable, "-c", CLIENT, server.url], capture_output=True, text=True, timeout=120,
                             env=env)
    finally:
        server.stop()
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout.splitlines()[-1]) == {"torch": False, "applied": 2}


class StepPolicy:
    """Chunk k holds `pose + k mm` along x, each after `sleep_s`; call `stop_at` starts `on_stop`
    and lingers half a second, so the server is gone before its reply."""

    def __init__(self, pose, stop_at=None, on_stop=None, sleep_s=0.0):
        self.pose, self.calls, self.stop_at, self.on_stop, self.sleep_s = np.asarray(pose), 0, stop_at, on_stop, sleep_s

    def predict_chunk(self, obs):
        self.calls += 1
        if self.calls == self.stop_at:
            threading.Thread(target=self.on_stop, daemon=True).start()
            time.sleep(0.5)
        time.sleep(self.sleep_s)
        return np.tile(self.pose + [0.001 * self.calls, 0, 0, 0, 0, 0], (30, 1)), None


def test_a_server_gone_mid_episode_leaves_the_robot_held_and_logged(env):
    holder = {}
    policy = StepPolicy(env.home_pose, stop_at=3, on_stop=lambda: holder["server"].stop())
    holder["server"] = server = serve(lambda: policy)
    with RemotePolicy(server.url) as remote, \
            ControlLoop(SimRobot(env), remote, config=RuntimeConfig(record_trace=True)) as loop:
        t0 = time.perf_counter()
        r = loop.run(seed=0, duration_s=6.0)
        wall_s = time.perf_counter() - t0
    s = r.summary
    assert s["chunks"]["applied"] == 2 and s["chunks"]["rejected"] == 4 and s["error"] is None
    reasons = [e["reason"] for e in r.events if e["event"] == "chunk_arrival" and e["status"] == "rejected"]
    assert all("ConnectionError" in why and "policy server" in why for why in reasons), reasons
    sent = r.trace["command"]
    assert np.all(sent[2 * 120:] == sent[-1])              # held since the last chunk ran out (2 s)
    assert s["safety"]["no_chunk"]["ticks"] >= 4 * 120 - 1 and wall_s < 30.0


def test_a_late_server_misses_deadlines_and_the_rollout_ends_with_the_robot_held(env):
    server = serve(lambda: StepPolicy(env.home_pose, sleep_s=1.0))
    try:
        cfg = RuntimeConfig(record_trace=True, ideal_deadline_s=0.3, max_missed_deadlines=2)
        with RemotePolicy(server.url, timeout_s=5.0) as remote, ControlLoop(SimRobot(env), remote, config=cfg) as loop:
            r = loop.run(seed=0, duration_s=10.0)
    finally:
        server.stop()
    s = r.summary
    assert s["error"]["reason"] == "policy_hung" and s["chunks"]["applied"] == 0
    sent = r.trace["command"]
    assert len(sent) > 0 and np.all(sent == sent[0])


def test_no_server_is_a_clear_connection_error():
    server = serve(lambda: ConstantPolicy(np.zeros(6)))
    url = server.url
    server.stop()
    with pytest.raises(ConnectionError, match="cannot reach the policy server"):
        RemotePolicy(url, connect_timeout_s=2.0)
    with pytest.raises(ValueError, match="ws://"):
        RemotePolicy("http://127.0.0.1:1")


def test_after_a_lost_server_the_next_request_reconnects_and_replays_the_episodes_reset(env):
    first = serve("scripted:privileged")
    port = first.port
    with RemotePolicy(first.url, task="erase_whiteboard") as remote:
        env.reset(seed=5)
        obs = env.observation()
        remote.reset(seed=5)
        expected = remote.predict_chunk(obs)[0]
        first.stop()
        with pytest.raises(ConnectionError, match="is gone|cannot reach"):
            remote.predict_chunk(obs)
        new, meta, spec = build("scripted:privileged")
        second = PolicyServer(new, meta, spec, port=port).start()
        try:
            got = remote.predict_chunk(obs)[0]          # a fresh state on the new server, reset again first
        finally:
            second.stop()
    assert remote.reconnects == 1 and np.array_equal(got, expected)


def test_fawam_serve_names_a_missing_policy_checkpoint_or_key_file(tmp_path, capsys):
    from fawam.cli import main

    assert main(["serve"]) == 2 and "--policy" in capsys.readouterr().err
    assert main(["serve", "--policy", str(tmp_path / "none")]) == 2 and "does not exist" in capsys.readouterr().err
    assert main(["serve", "--policy", "scripted:noisy", "--api-key-file", str(tmp_path / "k")]) == 2
    assert "API key file" in capsys.readouterr().err
    (tmp_path / "k").write_text("two words\n")
    with pytest.raises(ValueError, match="one key without spaces"):
        ServeCommand(policy="scripted:noisy", api_key_file=str(tmp_path / "k")).api_key()
    (tmp_path / "k").write_text("s3cret\n")
    assert ServeCommand(policy="scripted:noisy", api_key_file=str(tmp_path / "k")).api_key() == "s3cret"


class SlowFirstPolicy(StepPolicy):
    def predict_chunk(self, obs):
        if self.calls == 0:
            time.sleep(0.6)
        return super().predict_chunk(obs)


def test_a_late_reply_is_dropped_and_the_next_request_gets_its_own_on_the_same_connection():
    server = serve(lambda: SlowFirstPolicy(np.zeros(6)))
    try:
        with RemotePolicy(server.url, timeout_s=0.3) as remote:
            with pytest.raises(TimeoutError, match="no reply"):
                remote.predict_chunk({"wrench": np.zeros((60, 6)), "proprio": np.zeros(12), "instruction": "x"})
            remote.timeout_s = 5.0                      # the server answers in order: call 1 first, then ours
            actions, _ = remote.predict_chunk({"wrench": np.zeros((60, 6)), "proprio": np.zeros(12),
                                               "instruction": "x"})
    finally:
        server.stop()
    assert remote.reconnects == 0 and actions[0, 0] == pytest.approx(0.002)   # call 2's chunk, not call 1's
