"""The checkpoint directory (LeRobot's `pretrained_model/` layout, STYLE):

    config.json          everything needed to rebuild the models: stage, preset, model sizes,
                         windows (chunk, strides, action representation), tasks and instructions,
                         sampling steps, provenance (git commit, sources, training config)
    model.safetensors    tensors only, one prefix per module: autoencoder.*, video.*, action.*
    normalizer.json      normalisation statistics (fawam.data.normalize)

Loading is all-or-nothing: the file's tensor names and shapes are compared with the freshly
built modules first, and any difference (another preset, an ablation switch, a missing stage)
raises `CheckpointMismatchError` listing it, before a single tensor is copied. Then the files are
verified (`verify_checkpoint`), or `CheckpointDamagedError` names the file: each module's weights
against the sha256 id config.json records for it (`weights_id`); config.json's fields that define
what the weights mean (`DEFINING_FIELDS`: stage, model sizes, windows with the action
representation and task order, instructions) against the copy saved in the weights file's
metadata; normalizer.json against the sha256 saved there. Checkpoints written before that
metadata was recorded (the format version is still 1) load, their module ids verified. Nothing is pickled;
resumable training state lives next to it (fawam.train.trainer) as state dicts read with
`torch.load(weights_only=True)`.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import load_file, save_file

from fawam.data.normalize import STATS_FILE, Normalizer
from fawam.files import atomic_dir

CONFIG_FILE = "config.json"
WEIGHTS_FILE = "model.safetensors"
FORMAT = "fawam-checkpoint"
VERSION = 1
DEFINING_FIELDS = ("stage", "model", "windows", "instructions")
META_CONFIG, META_NORMALIZER = "defining_config", "normalizer_sha256"


class CheckpointMismatchError(ValueError):
    """A checkpoint that does not fit the configuration it is loaded into."""


class CheckpointDamagedError(CheckpointMismatchError):
    """A checkpoint whose files no longer match what was saved (flipped bytes, an edited field)."""


def weights_id(state_dict: dict[str, torch.Tensor]) -> str:
    """sha256 over names, shapes, dtypes and bytes of a state dict (16 hex digits): the identity of
    a set of weights wherever they are stored (keys the latent cache, records stage sources)."""
    h = hashlib.sha256()
    for k in sorted(state_dict):
        t = state_dict[k].detach().cpu().contiguous()
        h.update(f"{k}|{tuple(t.shape)}|{t.dtype}|".encode())
        h.update(t.view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()[:16]


def save_pretrained(directory, config: dict, modules: dict, normalizer: Normalizer | None = None,
                    extra_files: dict | None = None) -> Path:
    """Write config + weights (+ statistics, + `extra_files` {name: writer(path)}) atomically.

    `modules` maps a prefix to an nn.Module or a state dict."""
    directory = Path(directory)
    tensors, ids = {}, {}
    for prefix, m in modules.items():
        sd = m.state_dict() if hasattr(m, "state_dict") else m
        sd = {k: v.detach().cpu().contiguous() for k, v in sd.items()}
        ids[prefix] = weights_id(sd)
        tensors.update({f"{prefix}.{k}": v for k, v in sd.items()})
    config = {"format": FORMAT, "version": VERSION, **config, "modules": ids}
    with atomic_dir(directory) as tmp:
        save_file(tensors, str(tmp / WEIGHTS_FILE), metadata={"format": FORMAT, **save_record(config, normalizer)})
        (tmp / CONFIG_FILE).write_text(json.dumps(config, indent=1, sort_keys=False))
        if normalizer is not None:
            normalizer.save(tmp)
        for name, writer in (extra_files or {}).items():
            writer(tmp / name)
    return directory


def read_config(directory) -> dict:
    directory = Path(directory)
    path = directory / CONFIG_FILE
    if not path.is_file():
        raise FileNotFoundError(f"{directory} is not a checkpoint: no {CONFIG_FILE}")
    try:
        config = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise CheckpointMismatchError(f"{path} is not valid JSON ({e})") from e
    if config.get("format") != FORMAT:
        raise CheckpointMismatchError(f"{path} is not a fawam checkpoint (format {config.get('format')!r})")
    if int(config.get("version", 0)) > VERSION:
        raise CheckpointMismatchError(f"{path}: checkpoint version {config['version']} is newer than this "
                                      f"reader ({VERSION}); update fawam")
    if not (directory / WEIGHTS_FILE).is_file():
        raise FileNotFoundError(f"{directory} has {CONFIG_FILE} but no {WEIGHTS_FILE}")
    return config


def read_normalizer(directory) -> Normalizer | None:
    if not (Path(directory) / STATS_FILE).is_file():
        return None
    try:
        return Normalizer.load(directory)
    except ValueError as e:                     # NaN or malformed statistics: the file is damaged
        raise CheckpointDamagedError(str(e)) from e


def _flatten(d, prefix=""):
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = list(v) if isinstance(v, tuple) else v
    return out


# Config fields added (with these defaults) after runs and checkpoints were written: one written
# before reads as the default, so it resumes and loads as it did (its weights mean what they meant).
ADDED_WITH_DEFAULT = {"train.schedule": "constant", "model.action.force_entry": "adaln"}


def config_differences(saved: dict, expected: dict, ignore=(), names=("checkpoint", "expected")) -> list[str]:
    """'field: checkpoint X, expected Y' for every differing leaf of two nested dicts (`names`
    replaces the two labels); a field of ADDED_WITH_DEFAULT absent from one reads as its default."""
    a, b = _flatten(saved), _flatten(expected)
    out = []
    for k in sorted(set(a) | set(b)):
        if any(k == i or k.startswith(i + ".") for i in ignore):
            continue
        va, vb = (d.get(k, ADDED_WITH_DEFAULT.get(k, "<absent>")) for d in (a, b))
        if va != vb:
            out.append(f"{k}: {names[0]} {va!r}, {names[1]} {vb!r}")
    return out


def require_same_config(directory, saved: dict, expected: dict, what: str, ignore=()) -> None:
    diffs = config_differences(saved, expected, ignore)
    if diffs:
        shown = "; ".join(diffs[:8]) + (f"; ... ({len(diffs)} differences)" if len(diffs) > 8 else "")
        raise CheckpointMismatchError(f"checkpoint {directory} was made with another {what}: {shown}. "
                                      "Refusing to load it.")


# ---- integrity --------------------------------------------------------------------------------

def _canonical(obj) -> str:
    return json.dumps(obj, sort_keys=True, allow_nan=True)


def _defining(config: dict) -> dict:
    """The config fields that define what the weights mean, as JSON reads them back."""
    return json.loads(_canonical({k: config[k] for k in DEFINING_FIELDS if k in config}))


def save_record(config: dict, normalizer: Normalizer | None) -> dict:
    """The weights file's metadata: the defining config fields and the statistics' sha256."""
    record = {META_CONFIG: _canonical(_defining(config))}
    if normalizer is not None:
        record[META_NORMALIZER] = hashlib.sha256(_canonical(normalizer.to_dict()).encode()).hexdigest()
    return record


def read_weights(directory, tensors: bool = True):
    """The tensors of the directory's weights file (its metadata with `tensors=False`), or
    CheckpointDamagedError naming it when it is not readable safetensors (a damaged header)."""
    weights = Path(directory) / WEIGHTS_FILE
    try:
        if tensors:
            return load_file(str(weights))
        with safe_open(str(weights), framework="pt") as f:
            return f.metadata() or {}
    except SafetensorError as e:
        raise CheckpointDamagedError(f"{weights} is damaged: not readable as safetensors ({e}). "
                                     "Nothing was loaded.") from e


def verify_checkpoint(directory, tensors: dict[str, torch.Tensor] | None = None) -> None:
    """Raise CheckpointDamagedError, naming the file, unless the directory's files are what was
    saved (see the module docstring). `tensors`: the weights file, if already read."""
    directory = Path(directory)
    weights, config_path, stats_path = directory / WEIGHTS_FILE, directory / CONFIG_FILE, directory / STATS_FILE
    if tensors is None:
        tensors = read_weights(directory)
    config = read_config(directory)
    recorded = config.get("modules")
    if not isinstance(recorded, dict) or not recorded:
        raise CheckpointDamagedError(f"{config_path} records no module ids ('modules'); cannot verify {weights}")
    unclaimed = sorted(k for k in tensors if not any(k.startswith(p + ".") for p in recorded))
    if unclaimed:
        raise CheckpointDamagedError(f"{weights} is damaged: tensors {unclaimed[:4]} belong to no module "
                                     f"{CONFIG_FILE} records ({sorted(recorded)}). Nothing was loaded.")
    for prefix, want in sorted(recorded.items()):
        sd = {k[len(prefix) + 1:]: v for k, v in tensors.items() if k.startswith(prefix + ".")}
        if not sd:
            raise CheckpointDamagedError(f"{weights} is damaged: no tensors of module {prefix!r}, which "
                                         f"{CONFIG_FILE} records. Nothing was loaded.")
        got = weights_id(sd)
        if got != want:
            raise CheckpointDamagedError(f"{weights} is damaged: module {prefix!r} has id {got}, {CONFIG_FILE} "
                                         f"records {want}. Nothing was loaded.")
    meta = read_weights(directory, tensors=False)
    if META_CONFIG in meta:
        diffs = config_differences(json.loads(meta[META_CONFIG]), _defining(config), names=("saved", "now"))
        if diffs:
            shown = "; ".join(diffs[:8])
            raise CheckpointDamagedError(f"{config_path} was edited after saving: {shown}. These fields define what "
                                         "the weights mean; restore them. Nothing was loaded.")
    if META_NORMALIZER in meta:
        if not stats_path.is_file():
            raise CheckpointDamagedError(f"{stats_path} is missing; the weights were saved with statistics")
        got = hashlib.sha256(_canonical(json.loads(stats_path.read_text())).encode()).hexdigest()
        if got != meta[META_NORMALIZER]:
            raise CheckpointDamagedError(f"{stats_path} differs from the statistics saved with the weights "
                                         "(edited or damaged). Nothing was loaded.")


def load_modules(directory, modules: dict[str, torch.nn.Module]) -> None:
    """Load `prefix.*` tensors into each module, all or nothing (see the module docstring). A
    prefix may name a submodule of a saved module: `action.force_encoder` loads stage 2's force
    encoder alone (what the corrector of stage 3 reads)."""
    directory = Path(directory)
    tensors = read_weights(directory)
    problems = []
    for prefix, module in modules.items():
        expected = module.state_dict()
        got = {k[len(prefix) + 1:]: v for k, v in tensors.items() if k.startswith(prefix + ".")}
        if not got:
            problems.append(f"no '{prefix}.*' weights (the checkpoint holds {sorted({k.split('.')[0] for k in tensors})})")
            continue
        missing = sorted(set(expected) - set(got))
        unexpected = sorted(set(got) - set(expected))
        if missing:
            problems.append(f"{prefix}: missing {missing[:4]}{' ...' if len(missing) > 4 else ''}")
        if unexpected:
            problems.append(f"{prefix}: unexpected {unexpected[:4]}{' ...' if len(unexpected) > 4 else ''}")
        for k in sorted(set(expected) & set(got)):
            if tuple(expected[k].shape) != tuple(got[k].shape):
                problems.append(f"{prefix}.{k}: shape {tuple(got[k].shape)} in the checkpoint, "
                                f"{tuple(expected[k].shape)} in the model")
    if problems:
        shown = "; ".join(problems[:8]) + (f"; ... ({len(problems)} problems)" if len(problems) > 8 else "")
        raise CheckpointMismatchError(f"checkpoint {directory} does not fit this configuration: {shown}. "
                                      "Nothing was loaded.")
    verify_checkpoint(directory, tensors)
    for prefix, module in modules.items():
        module.load_state_dict({k[len(prefix) + 1:]: v for k, v in tensors.items() if k.startswith(prefix + ".")},
                               strict=True)
