"""The checkpoint directory (LeRobot's `pretrained_model/` layout, STYLE):

    config.json          everything needed to rebuild the models: stage, preset, model sizes,
                         windows (chunk, strides, action representation), tasks and instructions,
                         sampling steps, provenance (git commit, sources, training config)
    model.safetensors    tensors only, one prefix per module: autoencoder.*, video.*, action.*
    normalizer.json      normalisation statistics (fawam.data.normalize)

Loading is all-or-nothing: the file's tensor names and shapes are compared with the freshly
built modules first, and any difference (another preset, an ablation switch, a missing stage)
raises `CheckpointMismatchError` listing it, before a single tensor is copied. Nothing is pickled;
resumable training state lives next to it (fawam.train.trainer) as state dicts read with
`torch.load(weights_only=True)`.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file

from fawam.data.normalize import STATS_FILE, Normalizer
from fawam.files import atomic_dir

CONFIG_FILE = "config.json"
WEIGHTS_FILE = "model.safetensors"
FORMAT = "fawam-checkpoint"
VERSION = 1


class CheckpointMismatchError(ValueError):
    """A checkpoint that does not fit the configuration it is loaded into."""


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
        save_file(tensors, str(tmp / WEIGHTS_FILE), metadata={"format": FORMAT})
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
    return Normalizer.load(directory) if (Path(directory) / STATS_FILE).is_file() else None


def _flatten(d, prefix=""):
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = list(v) if isinstance(v, tuple) else v
    return out


def config_differences(saved: dict, expected: dict, ignore=()) -> list[str]:
    """'field: checkpoint X, expected Y' for every differing leaf of two nested dicts."""
    a, b = _flatten(saved), _flatten(expected)
    out = []
    for k in sorted(set(a) | set(b)):
        if any(k == i or k.startswith(i + ".") for i in ignore):
            continue
        if a.get(k, "<absent>") != b.get(k, "<absent>"):
            out.append(f"{k}: checkpoint {a.get(k, '<absent>')!r}, expected {b.get(k, '<absent>')!r}")
    return out


def require_same_config(directory, saved: dict, expected: dict, what: str, ignore=()) -> None:
    diffs = config_differences(saved, expected, ignore)
    if diffs:
        shown = "; ".join(diffs[:8]) + (f"; ... ({len(diffs)} differences)" if len(diffs) > 8 else "")
        raise CheckpointMismatchError(f"checkpoint {directory} was made with another {what}: {shown}. "
                                      "Refusing to load it.")


def load_modules(directory, modules: dict[str, torch.nn.Module]) -> None:
    """Load `prefix.*` tensors into each module, all or nothing (see the module docstring)."""
    directory = Path(directory)
    tensors = load_file(str(directory / WEIGHTS_FILE))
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
    for prefix, module in modules.items():
        module.load_state_dict({k[len(prefix) + 1:]: v for k, v in tensors.items() if k.startswith(prefix + ".")},
                               strict=True)
