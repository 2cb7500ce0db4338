"""Stage 3: train the force-guided residual corrector on intervention episodes (paper Sec. 3.3 and
Appendix; SPEC 5).

    fawam train --stage residual --preset small --out runs/small            # FAWAM's corrector
    fawam train --stage residual --variant res_only --out runs/small        # Table 2's "Res" row
    python -m fawam.train.residual --intervention-data data/interventions --out runs/small --epochs 500

Data: every intervention episode of the store (fawam.collect.interventions), every 30 Hz frame a
sample, built by the runtime corrector's own input builder
(fawam.policies.residual_corrector.corrector_features) from the recorded chunks (the upcoming
base actions and predicted wrenches of the current chunk, padded past its end) and the tracking
error of the last H_e executed steps (zero before the episode's first step). Label: the
operator's gate at that frame; target: the operator's residuals of the next H_r steps (steps
past the episode end are masked). Held out: episodes whose seed % 10 == 9 (as the world model's).

Training (Appendix): balanced batches of 64 intervention + 64 non-intervention samples, loss
MSE + lambda_gate * BCE (lambda_gate = 1), AdamW lr 3e-4, betas (0.9, 0.999), eps 1e-8, weight
decay 1e-6, 500 epochs (one epoch = as many batches as the training set fills, every sample seen
once on average; each class is drawn from its own seeded permutation stream, so a batch is a
function of (seed, step) and a resumed run repeats the uninterrupted one). The force encoder is
frozen: c_t is computed once for every sample before training (it cannot change), which is what
makes 500 epochs affordable on 2 CPU cores.

The force encoder comes from a stage-2 checkpoint (`--force-encoder runs/small/action/final`: its
`action.force_encoder.*` weights and its `wrench` statistics, the encoder's input normalisation);
without one a freshly initialised encoder is frozen instead (until the world model is trained).

Run directory: run.json, metrics.csv (epoch, step, loss, mse, bce, val_loss, val_mse, val_bce,
val_gate_acc, val_gate_precision, val_gate_recall, lr, elapsed_s), checkpoints/epoch_NNNN/
(config.json, model.safetensors, normalizer.json, training_state/), checkpoints/latest, final/.
A killed run continues from its last checkpoint when the same command runs again.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import shutil
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from fawam.data.normalize import Normalizer, Stats
from fawam.data.store import EpisodeStore, load_episode, read_meta
from fawam.data.windows import EpisodeTimeline, is_heldout
from fawam.models.force import ForceEncoder, ForceEncoderConfig
from fawam.models.residual import ResidualConfig, ResidualCorrector, corrector_loss, norm_names
from fawam.policies.residual_corrector import corrector_features
from fawam.policies.checkpoint import (CheckpointMismatchError, config_differences, load_modules, read_config,
                                       read_normalizer, save_pretrained, weights_id)

STAGE = "residual"
STATE_DIR = "training_state"
ENCODER_PREFIX = "action.force_encoder."     # where a stage-2 checkpoint keeps Enc_f
RESIDUAL_EPOCHS = {"tiny": 3, "small": 500, "paper": 500}
TAU_REPORT = 0.8                             # gate metrics at the paper's threshold


@dataclass
class ResidualTrainConfig:
    epochs: int = 500
    per_class: int = 64               # 64 intervention + 64 non-intervention samples per batch
    lr: float = 3e-4
    betas: tuple = (0.9, 0.999)
    eps: float = 1e-8
    weight_decay: float = 1e-6
    lambda_gate: float = 1.0
    seed: int = 0
    ckpt_every_epochs: int = 25
    eval_every_epochs: int = 5
    heldout_every: int = 10
    max_steps_per_epoch: int = 0      # 0: the training set's size / batch (smoke runs cap it)

    def validate(self) -> None:
        for name in ("epochs", "per_class", "ckpt_every_epochs", "eval_every_epochs", "heldout_every"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"ResidualTrainConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.lr <= 0 or self.weight_decay < 0 or self.lambda_gate < 0 or self.max_steps_per_epoch < 0:
            raise ValueError("lr must be > 0 and weight_decay, lambda_gate, max_steps_per_epoch >= 0")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["betas"] = list(self.betas)
        return d


# ---- samples ---------------------------------------------------------------------------------------

@dataclass
class Samples:
    """Every input, target and label of a set of frames, physical units. N samples."""

    wrench_window: np.ndarray     # [N, H_f, 6]
    proprio: np.ndarray           # [N, 12]
    base_actions: np.ndarray      # [N, H_p, 6] absolute targets
    pred_wrench: np.ndarray       # [N, H_p, 6]
    wrench_error: np.ndarray      # [N, H_e, 6]
    residual: np.ndarray          # [N, H_r, 6]
    mask: np.ndarray              # [N, H_r]
    gate: np.ndarray              # [N]
    episode: np.ndarray           # [N] index into `episodes`
    episodes: list = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.gate)

    @classmethod
    def concat(cls, parts: list["Samples"]) -> "Samples":
        eps, offset, out = [], 0, {}
        for p in parts:
            eps += p.episodes
        names = [f for f in cls.__dataclass_fields__ if f != "episodes"]
        for name in names:
            arrays = []
            for p in parts:
                a = getattr(p, name)
                if name == "episode":
                    a = a + offset
                    offset += len(p.episodes)
                arrays.append(a)
            out[name] = np.concatenate(arrays) if arrays else np.zeros((0,))
        return cls(**out, episodes=eps)


def episode_samples(path, config: ResidualConfig) -> Samples:
    """All samples of one intervention episode: frame k's inputs are what the runtime hands the
    corrector at that frame's step boundary, built by the same function."""
    ep = load_episode(path, images=False)
    if ep.meta.get("kind") != "intervention":
        raise ValueError(f"{path} is not an intervention episode (kind {ep.meta.get('kind')!r})")
    if config.uses_prediction and not ep.meta.get("predicted_wrench", False):
        raise ValueError(f"{path} was collected with a policy that predicts no wrench; the full corrector needs "
                         "it (train variant 'res_only')")
    c = config
    tl = EpisodeTimeline.from_episode(ep, window=c.force.window)
    f, ch = ep.frames, ep.streams["chunks"]
    T = tl.num_frames
    k = np.arange(T)
    # The chunk running at each frame (the last one to start applying) and the step within it.
    ci = np.searchsorted(np.asarray(ch["start_frame"], np.int64), k, side="right") - 1
    step = np.asarray(f["chunk_step"], np.int64)
    # The predicted wrench at the ends of executed steps j = k - H_e .. k - 1; before the episode's
    # first step the window holds zeros, and so does the prediction (zero error, as at runtime).
    j = k[:, None] - c.error_steps + np.arange(c.error_steps)[None]                   # [T, H_e]
    pred_ends = np.where((j >= 0)[..., None], np.asarray(f["base_wrench"], np.float64)[np.maximum(j, 0)], 0.0)
    feats = [corrector_features(c, tl.wrench_window(t), pred_ends[t], ch["actions"][ci[t]], ch["wrenches"][ci[t]],
                                int(step[t]), tl.proprio[t]) for t in range(T)]
    stack = {name: np.stack([x[name] for x in feats]) for name in feats[0]}
    r = k[:, None] + np.arange(c.residual_steps)[None]                                # [T, H_r]
    mask = (r < T).astype(np.float32)
    residual = np.asarray(f["residual"], np.float64)[np.minimum(r, T - 1)] * mask[..., None]
    return Samples(wrench_window=stack["wrench_window"], proprio=stack["proprio"], base_actions=stack["base_actions"],
                   pred_wrench=stack.get("pred_wrench", np.zeros((T, c.preview_steps, 6))),
                   wrench_error=stack.get("wrench_error", np.zeros((T, c.error_steps, 6))),
                   residual=residual, mask=mask, gate=np.asarray(f["gate"], np.float32),
                   episode=np.zeros(T, np.int64),
                   episodes=[{"path": str(path), "task": ep.task, "seed": int(ep.meta["seed"])}])


def _roots(root) -> list:
    return list(root) if isinstance(root, (list, tuple)) else [root]


def intervention_episodes(root, tasks=None) -> list[tuple[Path, dict]]:
    """(path, meta) of every intervention episode under `root` (one store or a list of them)."""
    out = []
    for r in _roots(root):
        store = EpisodeStore(r)
        if not store.root.is_dir():
            raise FileNotFoundError(f"intervention store {store.root} does not exist (fawam collect --interventions)")
        for task in (tasks or store.tasks()):
            for p in store.episodes(task):
                m = read_meta(p)
                if m.get("kind") == "intervention":
                    out.append((p, m))
    if not out:
        raise FileNotFoundError(f"no intervention episodes under {_roots(root)}" + (f" for {list(tasks)}" if tasks else ""))
    return out


def load_samples(root, config: ResidualConfig, tasks=None, heldout_every: int = 10) -> tuple[Samples, Samples | None]:
    """(train, held-out) samples of every intervention episode under root."""
    train, held = [], []
    for p, m in intervention_episodes(root, tasks):
        (held if is_heldout(int(m["seed"]), heldout_every) else train).append(episode_samples(p, config))
    if not train:
        raise ValueError(f"all intervention episodes under {root} are held out; collect more")
    return Samples.concat(train), (Samples.concat(held) if held else None)


# ---- normalisation ---------------------------------------------------------------------------------

def fit_normalizer(s: Samples, config: ResidualConfig, wrench_stats: Stats | None = None) -> Normalizer:
    """Statistics of the training samples (the encoder's wrench statistics when it is stage 2's)."""
    pos = s.gate > 0.5
    if not pos.any():
        raise ValueError("the training set holds no intervention frames (gate = 1): nothing to learn a residual from")
    n = Normalizer()
    n.add("wrench", wrench_stats or Stats.of(s.wrench_window))
    n.add("proprio", Stats.of(s.proprio))
    n.add("base_delta", Stats.of(s.base_actions - s.proprio[:, None, :6]))
    n.add("residual", Stats.of(s.residual[pos][s.mask[pos] > 0]))   # the corrections, not the zeros around them
    if config.uses_prediction:
        n.add("wrench_error", Stats.of(s.wrench_error))
    return n


def normalized_tensors(s: Samples, n: Normalizer, config: ResidualConfig, encoder: ForceEncoder,
                       batch: int = 4096) -> dict[str, torch.Tensor]:
    """The network's inputs for every sample, normalised, with c_t precomputed by the frozen encoder."""
    f32 = lambda x: torch.as_tensor(np.asarray(x, np.float32))  # noqa: E731
    c_t = []
    with torch.no_grad():
        w = f32(n.normalize("wrench", s.wrench_window))
        for i in range(0, len(w), batch):
            c_t.append(encoder.eval()(w[i:i + batch]))
    out = {"c_t": torch.cat(c_t) if c_t else torch.zeros(0, config.force.out_dim),
           "proprio": f32(n.normalize("proprio", s.proprio)),
           "base_delta": f32(n.normalize("base_delta", s.base_actions - s.proprio[:, None, :6])),
           "residual": f32(n.normalize("residual", s.residual)) * f32(s.mask)[..., None],
           "mask": f32(s.mask), "gate": f32(s.gate)}
    if config.uses_prediction:
        out["pred_wrench"] = f32(n.normalize("wrench", s.pred_wrench))
        out["wrench_error"] = f32(n.normalize("wrench_error", s.wrench_error))
    return out


# ---- balanced batches ------------------------------------------------------------------------------

class BalancedBatches:
    """Batch `step` = `per_class` intervention + `per_class` non-intervention sample indices.

    Each class is an endless stream of seeded permutations of its indices (a sample is not seen
    twice before every sample of its class was seen once); the batch is a pure function of
    (seed, step), so a resumed run draws the batches the uninterrupted run would have."""

    def __init__(self, gate: np.ndarray, per_class: int = 64, seed: int = 0):
        gate = np.asarray(gate)
        self.pos = np.flatnonzero(gate > 0.5)
        self.neg = np.flatnonzero(gate <= 0.5)
        if len(self.pos) == 0 or len(self.neg) == 0:
            raise ValueError(f"balanced batches need both classes: {len(self.pos)} intervention and "
                             f"{len(self.neg)} non-intervention samples")
        self.per_class, self.seed = int(per_class), int(seed)

    def steps_per_epoch(self) -> int:
        return max(1, math.ceil((len(self.pos) + len(self.neg)) / (2 * self.per_class)))

    def _take(self, idx: np.ndarray, cls: int, step: int) -> np.ndarray:
        n, k = len(idx), self.per_class
        pos = step * k + np.arange(k)                        # positions in the class's stream
        cycles, offs = pos // n, pos % n
        out = np.empty(k, np.int64)
        for c in np.unique(cycles):
            perm = np.random.default_rng([self.seed, cls, int(c)]).permutation(n)
            out[cycles == c] = idx[perm[offs[cycles == c]]]
        return out

    def batch(self, step: int) -> tuple[np.ndarray, np.ndarray]:
        """(intervention indices [per_class], non-intervention indices [per_class])."""
        return self._take(self.pos, 1, step), self._take(self.neg, 0, step)


# ---- the force encoder -----------------------------------------------------------------------------

def load_force_encoder(source, default_config: ForceEncoderConfig) -> tuple[ForceEncoder, Stats | None, dict]:
    """(frozen encoder, its wrench statistics or None, provenance) from a stage-2 checkpoint
    directory, or a fresh one for source None / "fresh"."""
    if source in (None, "", "fresh"):
        torch.manual_seed(0)             # a fresh encoder is the same one every time (seeded init)
        enc = ForceEncoder(default_config)
        return enc.requires_grad_(False).eval(), None, {"source": "fresh", "weights": weights_id(enc.state_dict())}
    from safetensors.torch import load_file

    directory = Path(source)
    config = read_config(directory)
    try:
        force_cfg = ForceEncoderConfig(**config["model"]["action"]["force"])
        uses_force = config["model"]["action"].get("use_force_obs", True)
    except (KeyError, TypeError) as e:
        raise CheckpointMismatchError(f"{directory}/config.json describes no action decoder force encoder ({e})") from e
    if not uses_force:
        raise CheckpointMismatchError(f"{directory} was trained without force observations ('Obs' off): no encoder")
    tensors = {k[len(ENCODER_PREFIX):]: v for k, v in load_file(str(directory / "model.safetensors")).items()
               if k.startswith(ENCODER_PREFIX)}
    if not tensors:
        raise CheckpointMismatchError(f"{directory}/model.safetensors holds no {ENCODER_PREFIX}* tensors")
    enc = ForceEncoder(force_cfg)
    enc.load_state_dict(tensors, strict=True)
    norm = read_normalizer(directory)
    if norm is None or "wrench" not in norm:
        raise CheckpointMismatchError(f"{directory} has no 'wrench' statistics: the encoder's input normalisation")
    return (enc.requires_grad_(False).eval(), norm.stats["wrench"],
            {"source": str(directory), "weights": weights_id(enc.state_dict())})


# ---- training --------------------------------------------------------------------------------------

METRIC_KEYS = ("epoch", "step", "loss", "mse", "bce", "val_loss", "val_mse", "val_bce", "val_gate_acc",
               "val_gate_precision", "val_gate_recall", "lr", "elapsed_s")


def _git_commit():
    from fawam.data.store import provenance

    p = provenance()
    return p.get("git_commit"), p.get("git_dirty")


@torch.no_grad()
def evaluate(model: ResidualCorrector, data: dict, lambda_gate: float, batch: int = 4096) -> dict:
    """Loss terms and the gate's accuracy, precision and recall at tau = 0.8 over a whole set."""
    model.eval()
    n = len(data["gate"])
    sums = {"mse": 0.0, "bce": 0.0}
    logits = []
    for i in range(0, n, batch):
        b = {k: v[i:i + batch] for k, v in data.items()}
        res, logit = model(b["proprio"], b["base_delta"], pred_wrench=b.get("pred_wrench"),
                           wrench_error=b.get("wrench_error"), c_t=b["c_t"])
        out = corrector_loss(res, logit, b["residual"], b["gate"], b["mask"], lambda_gate)
        for k in sums:
            sums[k] += float(out[k]) * len(b["gate"])
        logits.append(logit)
    g = torch.sigmoid(torch.cat(logits)) > TAU_REPORT
    y = data["gate"] > 0.5
    tp = int((g & y).sum())
    out = {"val_mse": sums["mse"] / n, "val_bce": sums["bce"] / n, "val_gate_acc": float((g == y).float().mean()),
           "val_gate_precision": tp / max(1, int(g.sum())), "val_gate_recall": tp / max(1, int(y.sum()))}
    out["val_loss"] = out["val_mse"] + lambda_gate * out["val_bce"]
    model.train()
    return out


def _latest(run_dir: Path) -> Path | None:
    pointer = run_dir / "checkpoints" / "latest"
    if not pointer.is_file():
        return None
    path = run_dir / "checkpoints" / pointer.read_text().strip()
    return path if (path / STATE_DIR / "trainer_state.json").is_file() else None


def train_residual(data_root, out_dir, model_config: ResidualConfig | None = None,
                   train_config: ResidualTrainConfig | None = None, force_encoder=None, tasks=None,
                   resume: bool = True, progress: bool = True) -> dict:
    """Train a corrector on the intervention episodes under `data_root` into the run directory
    `out_dir`; returns a summary (final metrics, checkpoint path). `force_encoder`: a stage-2
    checkpoint directory, "fresh"/None, or a ForceEncoder module (used frozen as given)."""
    mc = model_config or ResidualConfig()
    tc = train_config or ResidualTrainConfig()
    mc.validate()
    tc.validate()
    run_dir = Path(out_dir)
    t0 = time.perf_counter()
    if isinstance(force_encoder, ForceEncoder):
        encoder, wrench_stats = force_encoder.requires_grad_(False).eval(), None
        enc_info = {"source": "module", "weights": weights_id(encoder.state_dict())}
    else:
        encoder, wrench_stats, enc_info = load_force_encoder(force_encoder, mc.force)
    if encoder.config != mc.force:
        mc.force = encoder.config            # the encoder decides c_t's size
    train_s, held_s = load_samples(data_root, mc, tasks, tc.heldout_every)
    normalizer = fit_normalizer(train_s, mc, wrench_stats)
    commit, dirty = _git_commit()
    config = {"stage": STAGE, "model": mc.to_dict(), "train": tc.to_dict(), "force_encoder": enc_info,
              "data": {"root": [str(r) for r in _roots(data_root)], "tasks": sorted({e["task"] for e in train_s.episodes}),
                       "train_episodes": len(train_s.episodes), "heldout_episodes": len(held_s.episodes) if held_s else 0,
                       "train_samples": len(train_s), "train_intervention_samples": int((train_s.gate > 0.5).sum()),
                       "train_seeds": sorted(e["seed"] for e in train_s.episodes)},
              "norm_names": list(norm_names(mc)), "git_commit": commit, "git_dirty": dirty}
    ignored = ("train.epochs", "train.ckpt_every_epochs", "train.eval_every_epochs", "git_commit", "git_dirty")

    torch.manual_seed(tc.seed)
    model = ResidualCorrector(mc, encoder)
    opt = torch.optim.AdamW(model.trainable_parameters(), lr=tc.lr, betas=tuple(tc.betas), eps=tc.eps,
                            weight_decay=tc.weight_decay)
    run_dir.mkdir(parents=True, exist_ok=True)
    run_json = run_dir / "run.json"
    latest = _latest(run_dir)
    if run_json.is_file() and latest is not None:
        if not resume:
            raise ValueError(f"{run_dir} already holds a run; resume it or pick another --out / --run-name")
        diffs = config_differences(json.loads(run_json.read_text()), config, ignored)
        if diffs:
            raise CheckpointMismatchError(f"{run_dir} holds a run with another configuration ({'; '.join(diffs[:6])}); "
                                          "refusing to resume it")
    run_json.write_text(json.dumps(config, indent=1))
    data = normalized_tensors(train_s, normalizer, mc, encoder)
    val = normalized_tensors(held_s, normalizer, mc, encoder) if held_s else None
    batches = BalancedBatches(train_s.gate, tc.per_class, tc.seed)
    spe = batches.steps_per_epoch()
    if tc.max_steps_per_epoch:
        spe = min(spe, tc.max_steps_per_epoch)
    epoch, step = 0, 0
    metrics_path = run_dir / "metrics.csv"
    if latest is not None and resume:
        load_modules(latest, {"corrector": model})
        state = json.loads((latest / STATE_DIR / "trainer_state.json").read_text())
        opt.load_state_dict(torch.load(latest / STATE_DIR / "optimizer.pt", weights_only=True))
        torch.set_rng_state(torch.load(latest / STATE_DIR / "rng.pt", weights_only=True))
        epoch, step = int(state["epoch"]), int(state["step"])
        _truncate_metrics(metrics_path, step)
    elif metrics_path.exists():
        metrics_path.unlink()

    def save(directory: Path, with_state: bool) -> Path:
        def write_state(sdir: Path):
            sdir.mkdir()
            torch.save(opt.state_dict(), sdir / "optimizer.pt")
            torch.save(torch.get_rng_state(), sdir / "rng.pt")
            (sdir / "trainer_state.json").write_text(json.dumps({"epoch": epoch, "step": step}))
        return save_pretrained(directory, {**config, "epoch": epoch, "step": step}, {"corrector": model}, normalizer,
                               extra_files={STATE_DIR: write_state} if with_state else None)

    from tqdm.auto import tqdm

    bar = tqdm(total=tc.epochs, initial=epoch, desc="residual", unit="epoch", disable=not progress, dynamic_ncols=True)
    model.train()
    last = {}
    while epoch < tc.epochs:
        sums = {"loss": 0.0, "mse": 0.0, "bce": 0.0}
        for _ in range(spe):
            pos, neg = batches.batch(step)
            idx = torch.from_numpy(np.concatenate([pos, neg]))
            b = {k: v[idx] for k, v in data.items()}
            res, logit = model(b["proprio"], b["base_delta"], pred_wrench=b.get("pred_wrench"),
                               wrench_error=b.get("wrench_error"), c_t=b["c_t"])
            out = corrector_loss(res, logit, b["residual"], b["gate"], b["mask"], tc.lambda_gate)
            opt.zero_grad(set_to_none=True)
            out["loss"].backward()
            opt.step()
            for k in sums:
                sums[k] += float(out[k].detach())
            step += 1
        epoch += 1
        row = {"epoch": epoch, "step": step, **{k: v / spe for k, v in sums.items()}, "lr": tc.lr,
               "elapsed_s": round(time.perf_counter() - t0, 2)}
        if val is not None and (epoch % tc.eval_every_epochs == 0 or epoch == tc.epochs):
            row.update(evaluate(model, val, tc.lambda_gate))
        _append_metrics(metrics_path, row)
        last = row
        bar.set_postfix(loss=f"{row['loss']:.4f}", refresh=False)
        bar.update(1)
        if epoch % tc.ckpt_every_epochs == 0 or epoch == tc.epochs:
            path = save(run_dir / "checkpoints" / f"epoch_{epoch:04d}", with_state=True)
            (run_dir / "checkpoints" / "latest").write_text(path.name)
            _prune(run_dir / "checkpoints", keep=2)
    bar.close()
    final = save(run_dir / "final", with_state=False)
    return {"run_dir": str(run_dir), "final": str(final), "epochs": epoch, "steps": step, "steps_per_epoch": spe,
            "train_samples": len(train_s), "train_intervention_samples": int((train_s.gate > 0.5).sum()),
            "heldout_samples": len(held_s) if held_s else 0, "last": last,
            "wall_s": round(time.perf_counter() - t0, 2)}


def _append_metrics(path: Path, row: dict) -> None:
    new = not path.exists()
    with open(path, "a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=METRIC_KEYS, extrasaction="ignore")
        if new:
            w.writeheader()
        w.writerow({k: row.get(k, "") for k in METRIC_KEYS})


def _truncate_metrics(path: Path, step: int) -> None:
    if not path.exists():
        return
    with open(path) as f:
        rows = [r for r in csv.DictReader(f) if int(r["step"]) <= step]
    path.unlink()
    for r in rows:
        _append_metrics(path, r)


def _prune(ckpt_root: Path, keep: int) -> None:
    done = sorted(p for p in ckpt_root.glob("epoch_*") if (p / STATE_DIR / "trainer_state.json").is_file())
    for p in done[:-keep]:
        shutil.rmtree(p, ignore_errors=True)


# ---- command line ----------------------------------------------------------------------------------

def add_arguments(p: argparse.ArgumentParser, standalone: bool = False) -> None:
    """Options of stage 3. Wired into `fawam train` (whose parser already has --preset, --out,
    --run-name, --tasks, --seed, --lr, --resume, --threads, --no-progress) only the extras are
    added; `standalone` adds those shared ones too."""
    from fawam.presets import PRESET_NAMES

    if standalone:
        p.add_argument("--preset", choices=PRESET_NAMES, default="small")
        p.add_argument("--out", help="run root (default runs/<preset>)")
        p.add_argument("--run-name", help="directory under --out (default residual, or residual_res_only)")
        p.add_argument("--tasks", nargs="+")
        p.add_argument("--seed", type=int, dest="o_seed")
        p.add_argument("--lr", type=float, dest="o_lr")
        p.add_argument("--resume", choices=("auto", "never"), default="auto")
        p.add_argument("--threads", type=int)
        p.add_argument("--no-progress", action="store_true")
    g = p.add_argument_group("residual corrector (stage 3)")
    g.add_argument("--intervention-data", nargs="+", default=["data/interventions"],
                   help="intervention episode store(s)")
    g.add_argument("--variant", choices=("full", "res_only"), default="full",
                   help="full: the paper's inputs; res_only: c_t, base actions, proprio (Table 2's 'Res')")
    g.add_argument("--force-encoder", help="stage-2 checkpoint whose frozen encoder gives c_t, or 'fresh' "
                                           "(default: <out>/action/final if it exists, else fresh)")
    g.add_argument("--epochs", type=int, help="default: the preset's (tiny 3, small/paper 500)")
    g.add_argument("--lambda-gate", type=float, default=1.0)
    g.add_argument("--per-class", type=int, default=64, help="samples per class per batch (64 + 64)")
    g.add_argument("--ckpt-every-epochs", type=int, default=25)
    g.add_argument("--max-steps-per-epoch", type=int, default=0, help="cap (smoke runs); 0: the data's size")


def run_from_args(args: argparse.Namespace) -> int:
    from fawam.presets import get_preset, model_preset

    # One thread by default: batch-128 steps of a 256-wide MLP gain nothing from more (measured here).
    torch.set_num_threads(getattr(args, "threads", None) or 1)
    preset = getattr(args, "preset", "small") or "small"
    out = Path(getattr(args, "out", None) or os.path.join("runs", preset))
    name = getattr(args, "run_name", None) or ("residual" if args.variant == "full" else f"residual_{args.variant}")
    encoder = args.force_encoder
    if encoder is None:
        default = out / "action" / "final"
        encoder = str(default) if (default / "config.json").is_file() else "fresh"
    if encoder == "fresh":
        print("fawam train --stage residual: no stage-2 checkpoint; c_t comes from a fresh frozen force encoder",
              file=sys.stderr)
    mc = ResidualConfig(variant=args.variant, force=model_preset(preset).action.force)
    tc = ResidualTrainConfig(epochs=args.epochs or get_preset(RESIDUAL_EPOCHS, preset), per_class=args.per_class,
                             lambda_gate=args.lambda_gate, ckpt_every_epochs=args.ckpt_every_epochs,
                             max_steps_per_epoch=args.max_steps_per_epoch)
    if getattr(args, "o_seed", None) is not None:
        tc.seed = args.o_seed
    if getattr(args, "o_lr", None) is not None:
        tc.lr = args.o_lr
    result = train_residual(args.intervention_data, out / name, mc, tc, force_encoder=encoder,
                            tasks=getattr(args, "tasks", None), resume=getattr(args, "resume", "auto") == "auto",
                            progress=not getattr(args, "no_progress", False))
    print(json.dumps(result, indent=1))
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m fawam.train.residual", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(p, standalone=True)
    args = p.parse_args(argv)
    try:
        return run_from_args(args)
    except (ValueError, FileNotFoundError) as e:
        print(f"fawam train --stage residual: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
