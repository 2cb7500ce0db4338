"""A chunk policy from its spec, the one way collection, evaluation and benchmarks name a policy:

    scripted:<mode>     the task's scripted expert run open loop (fawam.policies.scripted); mode in
                        fawam.sim.experts.EXPERT_MODES, `scripted` alone meaning scripted:noisy
    <directory>         a checkpoint, by its config's policy type (POLICY_TYPES): "fawam" a
                        FawamPolicy (fawam.policies.fawam_policy; GE-Act is a FAWAM checkpoint with
                        every force part off), "vla" a VlaPolicy (the baselines, fawam.policies.vla_policy)

    policy = load_policy("scripted:noisy", env)
    loop.run(seed=seed)          # the loop resets the policy with the episode seed
"""

from __future__ import annotations

import importlib
from pathlib import Path

from fawam.policies.scripted import SCRIPTED_PREFIX

# policy type (config.json's "policy_type") -> its class (fawam.policies.base.ChunkPolicy), imported
# when a checkpoint of that type is loaded: a new method is one more line here.
POLICY_TYPES = {"fawam": "fawam.policies.fawam_policy:FawamPolicy",
                "vla": "fawam.policies.vla_policy:VlaPolicy"}
CORRECTOR_TYPE = "corrector"   # a stage-3 checkpoint (fawam.policies.residual_corrector), not a chunk policy

_CHECKPOINTS: dict = {}   # one policy per checkpoint and process: loading it costs seconds


def policy_type_of(config: dict) -> str:
    """The policy type of a checkpoint's config.json: its "policy_type". A checkpoint written
    before training recorded one is typed by its stage, as loading did then: "vla" the VLA
    baselines', "residual" a corrector's, any other a FAWAM stage's. Nothing is rewritten."""
    if "policy_type" in config:
        return config["policy_type"]
    return {"vla": "vla", "residual": CORRECTOR_TYPE}.get(config.get("stage"), "fawam")


def policy_class(policy_type: str, source="a checkpoint"):
    """The class loading checkpoints of `policy_type`; CheckpointMismatchError for another type."""
    if policy_type not in POLICY_TYPES:
        from fawam.policies.checkpoint import CheckpointMismatchError

        raise CheckpointMismatchError(f"{source} holds a {policy_type!r}, not a chunk policy; policy types: "
                                      f"{sorted(POLICY_TYPES)}")
    module, _, name = POLICY_TYPES[policy_type].partition(":")
    return getattr(importlib.import_module(module), name)


def parse_policy_spec(spec: str) -> tuple[str, str]:
    """'scripted:noisy' -> ('scripted', 'noisy'); anything else is a checkpoint path -> ('checkpoint', path)."""
    if spec.startswith(SCRIPTED_PREFIX + ":") or spec == SCRIPTED_PREFIX:
        from fawam.policies.scripted import SCRIPTED_MODES

        mode = spec.split(":", 1)[1] if ":" in spec else "noisy"
        if mode not in SCRIPTED_MODES:
            raise ValueError(f"policy {spec!r}: unknown scripted mode {mode!r}; valid: "
                             f"{[f'{SCRIPTED_PREFIX}:{m}' for m in SCRIPTED_MODES]}")
        return SCRIPTED_PREFIX, mode
    return "checkpoint", spec


def existing_checkpoint(path: str, what: str = "policy") -> str:
    """`path`, or the one error every command gives for a checkpoint that is not there (a path that
    is there but holds no checkpoint is read_config's to name)."""
    if not Path(path).exists():
        hint = " (or give scripted:<mode>)" if what == "policy" else ""
        raise FileNotFoundError(f"{what} checkpoint {path} does not exist{hint}")
    return path


def load_policy(spec: str, env):
    """The chunk policy named by `spec`, for episodes of `env` (a scripted policy reads its plan)."""
    return load_parsed_policy(*parse_policy_spec(spec), env)


def load_parsed_policy(kind: str, arg: str, env):
    """The chunk policy of a spec already parsed (parse_policy_spec's kind and argument)."""
    if kind == SCRIPTED_PREFIX:
        from fawam.policies.scripted import ScriptedChunkPolicy

        return ScriptedChunkPolicy(env, mode=arg)
    return load_checkpoint(arg)


def load_checkpoint(path: str):
    """The policy of a checkpoint directory, loaded once per process, all or nothing and its files
    verified: what `fawam serve` and `fawam eval` call before anything else, so a missing,
    mismatched or damaged checkpoint is one error naming it before any output."""
    if existing_checkpoint(path) not in _CHECKPOINTS:
        from fawam.policies.checkpoint import read_config

        cls = policy_class(policy_type_of(read_config(path)), path)
        _CHECKPOINTS[path] = cls.from_pretrained(path)
    return _CHECKPOINTS[path]


def policy_image_size(spec: str) -> tuple[int, int] | None:
    """(width, height) of the images a checkpoint policy reads; None for a scripted one (it reads none)."""
    kind, arg = parse_policy_spec(spec)
    if kind == SCRIPTED_PREFIX:
        return None
    from fawam.policies.checkpoint import read_config

    return image_size_of(read_config(existing_checkpoint(arg)))


def policy_chunk_len(spec: str) -> int:
    """Actions per chunk of a policy: a checkpoint's training windows; a scripted policy's the
    suite's (fawam.suite.CHUNK_LEN, the runtime's default: 30, 1 s)."""
    kind, arg = parse_policy_spec(spec)
    if kind == SCRIPTED_PREFIX:
        from fawam.suite import CHUNK_LEN

        return CHUNK_LEN
    from fawam.policies.checkpoint import read_config

    return chunk_len_of(read_config(existing_checkpoint(arg)))


def policy_suite_version(spec: str) -> str | None:
    """The suite version a checkpoint policy was trained on (one trained before the suite had
    versions: v0); None for a scripted policy or one trained on data not simulated here."""
    kind, arg = parse_policy_spec(spec)
    if kind == SCRIPTED_PREFIX:
        return None
    from fawam.policies.checkpoint import read_config

    return suite_version_of(read_config(existing_checkpoint(arg)))


# What a checkpoint's config.json says of its policy, for a command that has read it once.

def image_size_of(config: dict) -> tuple[int, int]:
    h, w = config["model"]["image_hw"]
    return int(w), int(h)


def chunk_len_of(config: dict) -> int:
    return int(config["windows"]["chunk_len"])


def suite_version_of(config: dict) -> str | None:
    data = config.get("data") or {}
    return data["suite_version"] if "suite_version" in data else "v0"
