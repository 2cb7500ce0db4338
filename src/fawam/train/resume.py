"""What resuming a training run reads (fawam.train.trainer): its step checkpoints, newest first, each
checked in every part before it is resumed from, and the RNG state saved in them; the training
time its metrics.csv records across processes; and SIGTERM, which stops a run with a checkpoint of
the step under way so that the resume loses nothing."""

from __future__ import annotations

import json
import random
import signal
import threading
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


def trained_seconds(rows: list[dict]) -> float:
    """The training time metrics.csv's rows record across the processes that wrote them: each
    process's elapsed_s counts from its own start, so a drop marks a resume, and the seconds are the
    sum of each process's last kept row (steps a killed process made after its last checkpoint
    were truncated away with their rows and are not counted)."""
    total, last = 0.0, None
    for r in rows:
        if not r.get("elapsed_s"):
            continue
        t = float(r["elapsed_s"])
        if last is not None and t < last:
            total += last
        last = t
    return total + (last or 0.0)


# ---- SIGTERM: stop after the step under way, with its checkpoint ------------------------------

class TrainingStopped(KeyboardInterrupt):
    """A training stopped by SIGTERM; every run it held has a checkpoint of its last step, and the
    same command resumes it. An interrupt, like Ctrl-C: no caller counts it as a failed run."""

    exit_status = 128 + signal.SIGTERM     # a command's exit status, as a shell gives a killed one


class StopOnSigterm:
    """While a training loop runs (in the main thread), SIGTERM only raises a flag the loop reads
    between steps; the previous handler comes back afterwards."""

    def __init__(self):
        self.signum: int | None = None
        self._old = None

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            self._old = signal.signal(signal.SIGTERM, self._on_signal)
        return self

    def __exit__(self, *exc):
        if self._old is not None:
            signal.signal(signal.SIGTERM, self._old)

    def _on_signal(self, signum, frame):
        self.signum = signum

    def asked(self, acc) -> bool:
        """Whether any process got the signal (a collective under several processes, so that all
        stop at the same step and their checkpoint's barrier meets)."""
        if acc.num_processes == 1:
            return self.signum is not None
        flag = torch.tensor([float(self.signum is not None)], device=acc.device)
        return bool(acc.reduce(flag, "sum").item() > 0)


def stop_here(trainers: list) -> None:
    """Checkpoint every trainer at the step it has reached (unless just written) and raise."""
    for t in trainers:
        if t.step != t.saved_step:
            t.save_checkpoint()
    steps = ", ".join(f"{t.run_dir} at step {t.step}" for t in trainers)
    raise TrainingStopped(f"stopped by SIGTERM; checkpointed {steps}; the same command resumes")
