"""What one `fawam eval` asks for (the CLI's options are these fields), and which of them define
the episodes: a rerun into the same directory may change how many trials, which tasks, how many
workers and videos, but not what an episode computes (`episode_config`). `resolve_policy` reads
what the evaluation needs of its policy once, into a PolicySource that the rest is given."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

from fawam.presets import EVAL_FIRST_SEED
from fawam.runtime.config import RuntimeConfig
from fawam.suite import DEFAULT_SUITE_VERSION, SUITE_VERSIONS, TASK_NAMES, WRENCH_HZ

# Fields that change which episodes run or how, never what one episode computes.
RESUMABLE_FIELDS = ("tasks", "trials", "first_seed", "workers", "videos", "out", "progress")


def _help(text: str, **more) -> dict:
    return {"help": text, **more}


@dataclass(frozen=True)
class EvalCommand:
    policy: str | None = field(default=None, metadata=_help(
        "the base policy: a policy checkpoint directory (FAWAM or a VLA baseline) or scripted:<mode> (required)"))
    remote: str | None = field(default=None, metadata=_help(
        "ws://host:port of a policy server (fawam serve) to ask for the chunks instead of --policy; the "
        "corrector and the safety layer still run here"))
    corrector: str | None = field(default=None, metadata=_help(
        "a residual corrector checkpoint (stage 3) in the loop at --corrector-hz (default: none)"))
    corrector_hz: float = field(default=RuntimeConfig.corrector_hz, metadata=_help(
        "corrector rate: the paper's 10 Hz, or any whole divisor of the 120 Hz wrench rate up to 120 "
        "(a reported variant)"))
    tasks: tuple[str, ...] | None = field(default=None, metadata=_help(
        "evaluate these tasks only (default: all four)", choices=TASK_NAMES))
    trials: int = field(default=20, metadata=_help("episodes per task, on seeds first_seed + 0 .. trials - 1"))
    first_seed: int = field(default=EVAL_FIRST_SEED, metadata=_help(
        f"env seed of trial 0 (default {EVAL_FIRST_SEED:,}; training and intervention seeds lie below it)"))
    suite_version: str | None = field(default=None, metadata=_help(
        "the suite to evaluate on: v1 (the FR3 arm) or v0 (the floating tool); default: the one the policy "
        f"was trained on ({DEFAULT_SUITE_VERSION} for a scripted or served policy)", choices=SUITE_VERSIONS))
    other_suite: bool = field(default=False, metadata=_help(
        "allow evaluating a checkpoint on another suite version than the one it was trained on"))
    perturbation: bool = field(default=False, metadata=_help("apply each task's mid-episode perturbation"))
    tau: float = field(default=RuntimeConfig.tau, metadata=_help("gate threshold: the residual applies iff gate > tau"))
    latency_aware: bool = field(default=False, metadata=_help(
        "inference costs its measured wall time in simulated time (default: ideal, free inference)"))
    chunk_period_s: float | None = field(default=None, metadata=_help(
        "time between chunk requests (default: the chunk's length, 1 s as the paper); a shorter "
        "replanning period is a reported variant, not the headline"))
    splice_blend_steps: int = field(default=0, metadata=_help(
        "a variant: fade each new chunk in from the last command over this many 30 Hz steps (default 0: off)"))
    workers: int = field(default=1, metadata=_help("parallel worker processes, one policy load each"))
    videos: int = field(default=0, metadata=_help(
        "an mp4 of each of the first N trials of every task (views, wrench vs prediction, gate)"))
    out: str = field(default="outputs/eval", metadata=_help("output directory (eval_info.json, episodes/, videos/)"))
    progress: bool = field(default=True, metadata=_help("progress bar"))

    @property
    def task_list(self) -> tuple[str, ...]:
        return tuple(self.tasks) if self.tasks else TASK_NAMES

    @property
    def out_dir(self) -> Path:
        return Path(self.out)

    def validate(self) -> None:
        if bool(self.policy) == bool(self.remote):
            raise ValueError("give --policy (a policy checkpoint directory or scripted:<mode>) or --remote "
                             "(ws://host:port of a policy server), one of them")
        if self.remote and not self.remote.startswith(("ws://", "wss://")):
            raise ValueError(f"--remote must be ws://host:port or wss://host:port, got {self.remote!r}")
        if self.suite_version is not None and self.suite_version not in SUITE_VERSIONS:
            raise ValueError(f"--suite-version {self.suite_version!r}: valid {SUITE_VERSIONS}")
        if self.first_seed < 0:
            raise ValueError(f"--first-seed must be >= 0, got {self.first_seed}")
        if self.trials < 1 or self.workers < 1 or self.videos < 0:
            raise ValueError(f"need trials >= 1, workers >= 1, videos >= 0; got {self.trials}, {self.workers}, "
                             f"{self.videos}")
        unknown = [t for t in self.task_list if t not in TASK_NAMES]
        if unknown:
            raise ValueError(f"unknown tasks {unknown}; valid: {list(TASK_NAMES)}")
        # The runtime decides which rates fit its 120 Hz wrench ticks; asked here, a bad
        # --corrector-hz is one usage error before any episode instead of an error in every one.
        # A chunk of T actions at 30 Hz is always whole wrench ticks: the policy's T is not read here.
        RuntimeConfig(**_runtime_fields(self)).ticks(WRENCH_HZ)


@dataclass(frozen=True)
class PolicySource:
    """Where one evaluation's chunks come from, resolved once before any episode (`resolve_policy`):
    the spec parsed, a checkpoint's config.json or a policy server's metadata read."""
    kind: str                             # "scripted", "checkpoint" or "remote"
    name: str                             # the scripted mode, the checkpoint directory or the server's URL
    chunk_len: int                        # T: actions per chunk, the loop's
    trained_suite: str | None             # the suite it was trained on (a server: serves); None: any
    image_size: tuple[int, int] | None    # (width, height) of the images it reads; None: it reads none
    checkpoint_ids: dict                  # {"policy": ..., "corrector": ...}: what the episode config names
    server_metadata: dict | None = None   # what a policy server sent on connecting


def resolve_policy(cmd: EvalCommand) -> PolicySource:
    """`cmd`'s policy and corrector, resolved once: a bad scripted mode is one ValueError naming the
    valid ones, a missing checkpoint the error every command gives. The ids are the checkpoints'
    module ids (config.json "modules"; a directory stays valid moved or copied), 'scripted:<mode>'
    for a scripted policy, the server's model_id for a remote one, None for no corrector."""
    from fawam.policies.checkpoint import read_config
    from fawam.policies.load import (chunk_len_of, existing_checkpoint, image_size_of, parse_policy_spec,
                                     suite_version_of)
    from fawam.suite import CHUNK_LEN

    kind, name = ("remote", cmd.remote) if cmd.remote else parse_policy_spec(cmd.policy)
    config = read_config(existing_checkpoint(name)) if kind == "checkpoint" else None   # named before the corrector
    corrector = read_config(existing_checkpoint(cmd.corrector, "corrector"))["modules"] if cmd.corrector else None
    if kind == "checkpoint":
        return PolicySource(kind, name, chunk_len_of(config), suite_version_of(config), image_size_of(config),
                            {"policy": config["modules"], "corrector": corrector})
    if kind == "remote":
        # A server's T is taken to be the paper's, as eval always has (its metadata's chunk_len is unread).
        meta = remote_metadata(name)
        size = meta.get("image_size")
        return PolicySource(kind, name, CHUNK_LEN, meta.get("suite_version"),
                            None if size is None else (int(size[0]), int(size[1])),
                            {"policy": meta.get("model_id"), "corrector": corrector}, server_metadata=meta)
    return PolicySource(kind, name, CHUNK_LEN, None, None, {"policy": f"scripted:{name}", "corrector": corrector})


def episode_config(cmd: EvalCommand, source: PolicySource, runtime: RuntimeConfig | None = None) -> dict:
    """Everything an episode's outcome depends on besides its task and seed: the policy (or the
    server) and the corrector by their ids (`source.checkpoint_ids`), the conditions, the runtime
    config (`runtime`, else `runtime_config(cmd, source)`) and the safety config."""
    from fawam.runtime import SafetyConfig

    runtime = runtime_config(cmd, source) if runtime is None else runtime
    config = {"checkpoint_ids": source.checkpoint_ids, "suite_version": cmd.suite_version,
              "perturbation": cmd.perturbation, "runtime": runtime.to_dict(), "safety": SafetyConfig().to_dict()}
    if cmd.remote:
        config["remote"] = cmd.remote
    return config


def remote_metadata(url: str) -> dict:
    """The metadata a policy server sends on connecting (one short connection)."""
    from fawam.runtime.remote import RemotePolicy

    with RemotePolicy(url) as remote:
        return dict(remote.metadata)


def with_suite_version(cmd: EvalCommand, source: PolicySource) -> EvalCommand:
    """`cmd` with its suite version decided: the one asked for, else the policy's training suite
    (a checkpoint trained before the suite had versions: v0; a policy server's: the one its
    metadata names), else the default. A policy is evaluated on another suite than its own only
    with `other_suite`."""
    import dataclasses

    trained = source.trained_suite
    version = cmd.suite_version or trained or DEFAULT_SUITE_VERSION
    if trained is not None and version != trained and not cmd.other_suite:
        what = f"the policy server {cmd.remote} serves" if cmd.remote else f"the policy {cmd.policy} was trained on"
        raise ValueError(f"{what} suite {trained}; evaluating it on {version} needs --other-suite")
    return dataclasses.replace(cmd, suite_version=version)


def config_id(config: dict) -> str:
    """A short digest of an episode config: records made under another one are never mixed in."""
    return hashlib.sha256(json.dumps(config, sort_keys=True, separators=(",", ":")).encode()).hexdigest()[:16]


def _runtime_fields(cmd: EvalCommand) -> dict:
    return {"corrector_hz": float(cmd.corrector_hz), "tau": float(cmd.tau), "latency_aware": bool(cmd.latency_aware),
            "chunk_period_s": cmd.chunk_period_s, "splice_blend_steps": int(cmd.splice_blend_steps)}


def runtime_config(cmd: EvalCommand, source: PolicySource, video: bool = False) -> RuntimeConfig:
    """The loop's config: the paper's rates (RuntimeConfig's defaults) but this run's corrector
    rate, its gate threshold and latency mode, the policy's chunk length (30 for the paper's; the
    `tiny` preset's checkpoints hold 8: a chunk is requested as the last one runs out, never after
    holding still), and the per-tick trace where a video is drawn from it."""
    return RuntimeConfig(**_runtime_fields(cmd), record_trace=video, chunk_len=source.chunk_len)
