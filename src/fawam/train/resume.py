"""What resuming a training run reads (fawam.train.trainer): its step checkpoints, newest first, each
checked in every part before it is resumed from, and the RNG state saved in them."""

from __future__ import annotations

import json
import random
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file

from fawam.policies.checkpoint import WEIGHTS_FILE, CheckpointDamagedError, verify_checkpoint

STATE_DIR = "training_state"


def rng_state() -> dict:
    np_state = np.random.get_state()
    return {"torch": torch.get_rng_state(), "numpy_keys": torch.from_numpy(np_state[1].astype(np.int64)),
            "numpy_pos": int(np_state[2]), "numpy_has_gauss": int(np_state[3]), "numpy_gauss": float(np_state[4]),
            "python": list(random.getstate()[1]), "python_version": int(random.getstate()[0])}


def set_rng_state(s: dict) -> None:
    torch.set_rng_state(s["torch"])
    np.random.set_state(("MT19937", s["numpy_keys"].numpy().astype(np.uint32), s["numpy_pos"],
                         s["numpy_has_gauss"], s["numpy_gauss"]))
    random.setstate((s["python_version"], tuple(s["python"]), None))


class CheckpointDamagedWarning(UserWarning):
    """A damaged training checkpoint was skipped; the run resumed from an older one."""


def checkpoint_dirs(run_dir: Path) -> list[Path]:
    """The run's step checkpoints, newest first (the names are zero-padded steps)."""
    root = Path(run_dir) / "checkpoints"
    return sorted((p for p in root.glob("step_*") if p.is_dir()), reverse=True) if root.is_dir() else []


def read_resume_state(path: Path, deepspeed: bool = False) -> dict:
    """What a resume reads from the checkpoint at `path` (step, rng, optimiser and scheduler state),
    after checking every part: config, weights and statistics as saved (verify_checkpoint), the
    training state readable and at the step the directory is named after. Raises
    CheckpointDamagedError naming the checkpoint and what is wrong."""
    try:
        verify_checkpoint(path, load_file(str(path / WEIGHTS_FILE)))
        sdir = path / STATE_DIR
        step = int(json.loads((sdir / "trainer_state.json").read_text())["step"])
        if path.name != f"step_{step:07d}":
            raise ValueError(f"{STATE_DIR}/trainer_state.json is at step {step}")
        state = {"step": step, "rng": torch.load(sdir / "rng.pt", weights_only=True)}
        if deepspeed:
            if not (sdir / "accelerate").is_dir():
                raise FileNotFoundError(f"no {STATE_DIR}/accelerate")
        else:
            state["optimizer"] = torch.load(sdir / "optimizer.pt", weights_only=True)
            state["scheduler"] = torch.load(sdir / "scheduler.pt", weights_only=True)
        return state
    except Exception as e:  # noqa: BLE001 - any failure to read a part means a damaged checkpoint
        raise CheckpointDamagedError(f"checkpoint {path} is damaged ({type(e).__name__}: {e})") from e
