"""`fawam serve`: a policy spec (fawam.policies.load) behind the policy server, one policy state per
connection, and the metadata a client gets on connect.

    fawam serve --policy runs/small/action/final                  # ws://127.0.0.1:8000, GET /healthz
    fawam serve --policy runs/small/action/final --host 0.0.0.0 --api-key-file ~/.fawam_key
    fawam serve --policy scripted:noisy --port 8001

A checkpoint (FAWAM or a VLA baseline) is loaded once; each connection gets its `fork()`: the same
networks, its own memory frames and sampler. A scripted policy (scripted:<mode>) is served too, with a simulated
env per connection: the scripted expert plans from its episode's true geometry (it is privileged,
not a vision policy), so its client must name the task and seed in its reset,
{"reset": True, "seed": s, "task": t}, and the server resets its own copy of that task's env with
that seed, which has the same geometry as the robot's episode. Its chunks are then those of the
in-process scripted policy, bit for bit; a request before such a reset is refused. The expert's
plan depends on the simulated robot (suite v1's arm and v0's floating tool differ in its force
loop gain), so a scripted server plans on one suite version (`--suite-version`) and says which in
its metadata, as a checkpoint's server says the suite it was trained on; `fawam eval --remote`
refuses a server of another suite than its own unless asked (`--other-suite`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

from fawam.serving.server import DEFAULT_MAX_MESSAGE_BYTES, ObservationSpec, PolicyServer
from fawam.suite import CHUNK_LEN, CONTROL_HZ, DEFAULT_SUITE_VERSION, SUITE_VERSIONS, TASK_NAMES, WRENCH_HZ

LOOPBACK = ("127.0.0.1", "localhost", "::1")


@dataclass(frozen=True)
class ServeCommand:
    policy: str | None = field(default=None, metadata={
        "help": "a policy checkpoint directory (FAWAM or a VLA baseline) or scripted:<mode> (required)"})
    suite_version: str = field(default=DEFAULT_SUITE_VERSION, metadata={
        "help": f"the suite a scripted policy plans on ({', '.join(SUITE_VERSIONS)}); "
                "a checkpoint's is its training suite"})
    host: str = field(default="127.0.0.1", metadata={"help": "address to bind (0.0.0.0: every interface)"})
    port: int = field(default=8000, metadata={"help": "TCP port (0: any free one)"})
    api_key_file: str | None = field(default=None, metadata={
        "help": "a file holding the API key clients must send (Authorization: Api-Key <key>); default: none"})
    max_message_bytes: int = field(default=DEFAULT_MAX_MESSAGE_BYTES, metadata={
        "help": "largest message accepted; a larger one closes its connection (code 1009)"})
    workers: int = field(default=1, metadata={"help": "inference threads shared by all connections"})

    def __post_init__(self):
        if self.suite_version not in SUITE_VERSIONS:
            raise ValueError(f"--suite-version must be one of {list(SUITE_VERSIONS)}, got {self.suite_version!r}")

    def api_key(self) -> str | None:
        if self.api_key_file is None:
            return None
        path = Path(self.api_key_file).expanduser()
        if not path.is_file():
            raise FileNotFoundError(f"API key file {path} does not exist")
        key = path.read_text().strip()
        if not key or any(c.isspace() for c in key):
            raise ValueError(f"API key file {path} must hold one key without spaces")
        return key


class ScriptedSession:
    """A scripted chunk policy for one connection, with its own env of the client's task."""

    def __init__(self, mode: str, suite_version: str = DEFAULT_SUITE_VERSION):
        self.mode, self.suite_version, self.task, self.env, self.policy = mode, suite_version, None, None, None

    def reset(self, seed: int | None = None, task: str | None = None) -> None:
        from fawam.policies.scripted import ScriptedChunkPolicy
        from fawam.sim import make_env

        if task not in TASK_NAMES:
            raise ValueError(f"a scripted policy plans from its task's geometry: reset with task in {list(TASK_NAMES)}"
                             f" and the episode's seed, got task {task!r}")
        if task != self.task:
            self.close()
            self.env, self.task = make_env(task, render=False, suite_version=self.suite_version), task
        self.env.reset(seed=seed)
        self.policy = ScriptedChunkPolicy(self.env, mode=self.mode)
        self.policy.reset(seed=seed)

    def predict_chunk(self, obs):
        if self.policy is None:
            raise ValueError('a scripted policy needs {"reset": true, "seed": s, "task": t} before its first request')
        return self.policy.predict_chunk(obs)

    def close(self) -> None:
        if self.env is not None:
            self.env.close()
            self.env = self.policy = None


def _rates() -> dict:
    from fawam.runtime import RuntimeConfig

    rc = RuntimeConfig()
    return {"wrench": WRENCH_HZ, "obs": rc.obs_hz, "action": rc.action_hz, "chunk": 1.0 / rc.period_s,
            "control": CONTROL_HZ}


def build(spec: str, suite_version: str = DEFAULT_SUITE_VERSION):
    """(new_policy, metadata, observation spec) for a policy spec; a scripted policy plans on
    `suite_version`, a checkpoint's metadata names its training suite."""
    from fawam.data.store import provenance
    from fawam.policies.load import load_checkpoint, parse_policy_spec, policy_suite_version

    kind, arg = parse_policy_spec(spec)
    prov = provenance()
    meta = {"policy": spec, "protocol": "openpi-msgpack-numpy", "action_dim": 6, "proprio_dim": 12,
            "rates_hz": _rates(), "git_commit": prov["git_commit"], "git_dirty": prov["git_dirty"],
            "fawam_version": prov["fawam_version"]}
    if kind == "scripted":
        from fawam.sim import env_class

        meta.update(chunk_len=CHUNK_LEN, wrench_window=60, cameras=[], image_size=None, predicts_wrench=True,
                    tasks=list(TASK_NAMES), instructions={t: env_class(t).instruction for t in TASK_NAMES},
                    model_id=spec, needs_reset_with_task=True, suite_version=suite_version)
        return (lambda: ScriptedSession(arg, suite_version)), meta, ObservationSpec(wrench_window=60)
    from fawam.policies.checkpoint import read_config

    base = load_checkpoint(arg)
    w, p = base.windows, base.preset
    H, W = p.image_hw
    meta.update(chunk_len=int(w.chunk_len), wrench_window=int(w.wrench_window), cameras=list(w.cameras),
                image_size=[int(W), int(H)], predicts_wrench=base.predicts_wrench, tasks=list(w.tasks),
                instructions=dict(base.instructions), model_id=read_config(arg)["modules"],
                needs_reset_with_task=False, suite_version=policy_suite_version(arg))
    spec_ = ObservationSpec(cameras=tuple(w.cameras), image_hw=(int(H), int(W)), wrench_window=int(w.wrench_window))
    return base.fork, meta, spec_


def run(cmd: ServeCommand) -> int:
    if not cmd.policy:
        raise ValueError("give --policy: a policy checkpoint directory or scripted:<mode>")
    key = cmd.api_key()
    new_policy, meta, spec = build(cmd.policy, cmd.suite_version)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    if cmd.host not in LOOPBACK and key is None:
        logging.getLogger("fawam.serving").warning("serving on %s without an API key: anyone who reaches the port "
                                                   "can drive the policy", cmd.host)
    PolicyServer(new_policy, meta, spec, cmd.host, cmd.port, key, cmd.max_message_bytes, cmd.workers).serve_forever()
    return 0
