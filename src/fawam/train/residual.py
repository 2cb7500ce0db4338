"""Stage 3: train the force-guided residual corrector on intervention episodes (paper Sec. 3.3 and
Appendix; SPEC 5).

    fawam train --stage residual --preset small --out runs/small            # FAWAM's corrector
    fawam train --stage residual --variant res_only --out runs/small        # Table 2's "Res" row
    fawam train --stage residual --intervention-data data/interventions --out runs/small --epochs 500

Data: every intervention episode of the store (fawam.collect.interventions), every 30 Hz frame a
sample, built by the runtime corrector's own input builder
(fawam.policies.residual_corrector.corrector_features) from a CorrectorInputs
(fawam.runtime.corrector) as the runtime's: the recorded chunks (the upcoming base actions and
predicted wrenches of the current chunk, padded past its end) and the tracking error of the last
H_e executed steps (zero before the episode's first step). Label: the
operator's gate at that frame; target: the operator's residuals of the next H_r steps (steps
past the episode end are masked). Held out: episodes whose seed % 10 == 9 (as the world model's).

Training (Appendix) runs on the one trainer (fawam.train.trainer) as a stage: balanced batches
of 64 intervention + 64 non-intervention samples (fawam.train.data.BalancedBatches, a function of
(seed, step), so a resumed run repeats the uninterrupted one), loss MSE + lambda_gate * BCE
(lambda_gate = 1), AdamW lr 3e-4, betas (0.9, 0.999), eps 1e-8, weight decay 1e-6 (on the weight
matrices, as for every stage), 500 epochs; one epoch = as many batches as the training set fills
(every sample seen once on average), so the trainer runs epochs * steps_per_epoch steps and
writes a metrics row per epoch. The force encoder is frozen: c_t is computed once for every
sample before training (it cannot change), which is what makes 500 epochs affordable on 2 CPU cores.

The force encoder comes from a stage-2 checkpoint (`--force-encoder runs/small/action/final`: the
module under its `action.force_encoder` prefix, and its `wrench` statistics, the encoder's input
normalisation). A base without one (a scripted chunk policy; `--force-encoder own`, the default
where <out>/action/final does not exist) gets the corrector's own encoder, trained with it
(fawam.models.residual: `train_encoder`); then c_t is computed per batch from the normalised
windows instead of once. `--force-encoder fresh` freezes a randomly initialised one (Table 2's
"Res" row, which must not see FAWAM's trained encoder).

Run directory: the trainer's (run.json, metrics.csv, checkpoints/step_NNNNNNN/, checkpoints/latest,
final/ with the module "corrector"); metrics.csv has the epoch means of loss, mse and bce and,
every `eval_every_epochs`, the held-out val_loss, val_mse, val_bce and the gate's accuracy,
precision and recall at tau = 0.8. A killed run continues from its last checkpoint when the same
command runs again (more epochs may be asked for).
"""

from __future__ import annotations

import functools
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn

from fawam.data.normalize import Normalizer, Stats
from fawam.data.store import EpisodeStore, load_episode
from fawam.data.windows import EpisodeTimeline, is_heldout
from fawam.models.force import ForceEncoder, ForceEncoderConfig
from fawam.models.residual import ResidualConfig, ResidualCorrector, corrector_loss, norm_names
from fawam.policies.checkpoint import CheckpointMismatchError, load_modules, read_config, read_normalizer, weights_id
from fawam.policies.residual_corrector import TICKS_PER_STEP, corrector_features
from fawam.presets import ResidualTrainConfig
from fawam.runtime.config import RuntimeConfig
from fawam.runtime.corrector import CorrectorInputs
from fawam.train.data import BalancedBatches, TensorSet
from fawam.train.stages import Stage, skipped_damaged, warn_if_nothing_held_out
from fawam.train.trainer import run_stage

STAGE = "residual"
ENCODER_PREFIX = "action.force_encoder"      # where a stage-2 checkpoint keeps Enc_f
OWN = "own"                                   # --force-encoder own: the corrector trains its own encoder
TAU_REPORT = RuntimeConfig.tau               # gate metrics at the paper's threshold (the runtime's default)
VAL_KEYS = ("val_loss", "val_mse", "val_bce", "val_gate_acc", "val_gate_precision", "val_gate_recall")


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
    # The predicted window: executed step j's predicted wrench (the one at its end, as the runtime's
    # window holds it there) held over its 4 samples, for the steps j = k - n .. k - 1 the window
    # spans; the features read it at step ends only. Before the episode's first step the window
    # holds zeros, and so does the prediction (zero error, as at runtime).
    pred_window = [None] * T
    if c.uses_prediction:
        n = -(-c.force.window // TICKS_PER_STEP)
        j = k[:, None] - n + np.arange(n)[None]                                       # [T, n]
        held = np.where((j >= 0)[..., None], np.asarray(f["base_wrench"], np.float64)[np.maximum(j, 0)], 0.0)
        pred_window = np.repeat(held, TICKS_PER_STEP, axis=1)[:, -c.force.window:]   # [T, H_f, 6]
    feats = [corrector_features(c, CorrectorInputs(tl.wrench_window(t), pred_window[t], ch["actions"][ci[t]],
                                                   ch["wrenches"][ci[t]], int(step[t]), tl.proprio[t]))
             for t in range(T)]
    stack = {name: np.stack([x[name] for x in feats]) for name in feats[0]}
    r = k[:, None] + np.arange(c.residual_steps)[None]                                # [T, H_r]
    # Steps past the episode's end, and past the end of the chunk running at frame k: the runtime
    # applies a residual to the chunk it was computed on only, and the next chunk's base (a jump
    # the corrector cannot know) would make those targets noise.
    left = np.asarray(ch["actions"]).shape[1] - step                                  # [T] steps of the chunk left
    mask = ((r < T) & (np.arange(c.residual_steps)[None] < left[:, None])).astype(np.float32)
    residual = np.asarray(f["residual"], np.float64)[np.minimum(r, T - 1)] * mask[..., None]
    gate = np.asarray(f["gate"], np.float32)
    # A later round (a corrector in the loop): where the corrector acted and the operator let it,
    # nothing says what was right, so those frames are no samples (their residuals stay targets).
    keep = ~((gate < 0.5) & (np.asarray(f["corrector_active"]) > 0)) if "corrector_active" in f else np.ones(T, bool)
    return Samples(wrench_window=stack["wrench_window"][keep], proprio=stack["proprio"][keep],
                   base_actions=stack["base_actions"][keep],
                   pred_wrench=stack.get("pred_wrench", np.zeros((T, c.preview_steps, 6)))[keep],
                   wrench_error=stack.get("wrench_error", np.zeros((T, c.error_steps, 6)))[keep],
                   residual=residual[keep], mask=mask[keep], gate=gate[keep],
                   episode=np.zeros(int(keep.sum()), np.int64),
                   episodes=[{"path": str(path), "task": ep.task, "seed": int(ep.meta["seed"]),
                             "operator_id": ep.meta.get("operator_id")}])


def _roots(root) -> list:
    return list(root) if isinstance(root, (list, tuple)) else [root]


def intervention_episodes(root, tasks=None, skipped: list | None = None) -> list[tuple[Path, dict]]:
    """(path, meta) of every intervention episode under `root` (one store or a list of them),
    meta.json and files verified. Damaged episodes are skipped with one CorruptEpisodeWarning per
    store naming them; `skipped`, if given, receives their (path, reason)."""
    out = []
    for r in _roots(root):
        store = EpisodeStore(r)
        if not store.root.is_dir():
            raise FileNotFoundError(f"intervention store {store.root} does not exist (fawam collect --interventions)")
        out += store.scan(tasks or None, keep=lambda m: m.get("kind") == "intervention")
        if skipped is not None:
            skipped += store.skipped
    if not out:
        raise FileNotFoundError(f"no intervention episodes under {_roots(root)}" + (f" for {list(tasks)}" if tasks else ""))
    return out


def load_samples(root, config: ResidualConfig, tasks=None, heldout_every: int = 10,
                 skipped: list | None = None) -> tuple[Samples, Samples | None]:
    """(train, held-out) samples of every intervention episode under root; `skipped`, if given,
    receives the damaged episodes left out, (path, reason) each."""
    train, held = [], []
    for p, m in intervention_episodes(root, tasks, skipped):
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
    """The network's inputs for every sample, normalised, with c_t precomputed by a frozen encoder
    (the normalised wrench windows instead where the encoder trains with the corrector)."""
    f32 = lambda x: torch.as_tensor(np.asarray(x, np.float32))  # noqa: E731
    w = f32(n.normalize("wrench", s.wrench_window))
    if config.train_encoder:
        first = {"wrench_window": w}
    else:
        c_t = []
        with torch.no_grad():
            for i in range(0, len(w), batch):
                c_t.append(encoder.eval()(w[i:i + batch]))
        first = {"c_t": torch.cat(c_t) if c_t else torch.zeros(0, config.force.out_dim)}
    out = {**first,
           "proprio": f32(n.normalize("proprio", s.proprio)),
           "base_delta": f32(n.normalize("base_delta", s.base_actions - s.proprio[:, None, :6])),
           "residual": f32(n.normalize("residual", s.residual)) * f32(s.mask)[..., None],
           "mask": f32(s.mask), "gate": f32(s.gate)}
    if config.uses_prediction:
        out["pred_wrench"] = f32(n.normalize("wrench", s.pred_wrench))
        out["wrench_error"] = f32(n.normalize("wrench_error", s.wrench_error))
    return out


# ---- the force encoder -----------------------------------------------------------------------------

def load_force_encoder(source, default_config: ForceEncoderConfig) -> tuple[ForceEncoder, Stats | None, dict]:
    """(encoder, its wrench statistics or None, provenance) from a stage-2 checkpoint directory
    (frozen), a fresh frozen one for source None / "fresh", or a fresh one to train with the
    corrector for "own"."""
    if source in (None, "", "fresh", OWN):
        torch.manual_seed(0)             # a fresh encoder is the same one every time (seeded init)
        enc = ForceEncoder(default_config)
        name = OWN if source == OWN else "fresh"
        enc = enc if name == OWN else enc.requires_grad_(False).eval()
        return enc, None, {"source": name, "weights": weights_id(enc.state_dict())}
    directory = Path(source)
    config = read_config(directory)
    try:
        force_cfg = ForceEncoderConfig(**config["model"]["action"]["force"])
        uses_force = config["model"]["action"].get("use_force_obs", True)
    except (KeyError, TypeError) as e:
        raise CheckpointMismatchError(f"{directory}/config.json describes no action decoder force encoder ({e})") from e
    if not uses_force:
        raise CheckpointMismatchError(f"{directory} was trained without force observations ('Obs' off): no encoder")
    enc = ForceEncoder(force_cfg)
    load_modules(directory, {ENCODER_PREFIX: enc})
    norm = read_normalizer(directory)
    if norm is None or "wrench" not in norm:
        raise CheckpointMismatchError(f"{directory} has no 'wrench' statistics: the encoder's input normalisation")
    return (enc.requires_grad_(False).eval(), norm.stats["wrench"],
            {"source": str(directory), "weights": weights_id(enc.state_dict())})


# ---- the stage on the trainer ----------------------------------------------------------------------

class CorrectorTrain(nn.Module):
    """What the trainer optimises: the corrector on a batch of precomputed inputs -> its loss."""

    def __init__(self, corrector: ResidualCorrector, lambda_gate: float):
        super().__init__()
        self.model, self.lambda_gate = corrector, float(lambda_gate)

    def forward(self, batch):
        res, logit = _outputs(self.model, batch)
        return corrector_loss(res, logit, batch["residual"], batch["gate"], batch["mask"], self.lambda_gate)


def _outputs(model: ResidualCorrector, b: dict) -> tuple[torch.Tensor, torch.Tensor]:
    """(residual [B, H_r, 6], gate logit [B]) of a batch of precomputed, normalised inputs."""
    return model(b["proprio"], b["base_delta"], wrench_window=b.get("wrench_window"), pred_wrench=b.get("pred_wrench"),
                 wrench_error=b.get("wrench_error"), c_t=b.get("c_t"))


@torch.no_grad()
def evaluate(model: ResidualCorrector, data: dict | None, lambda_gate: float, batch: int = 4096) -> dict:
    """Loss terms and the gate's accuracy, precision and recall at tau = 0.8 over a whole set
    ({} without one)."""
    if data is None:
        return {}
    model.eval()
    device = next(model.parameters()).device
    n = len(data["gate"])
    sums = {"mse": 0.0, "bce": 0.0}
    logits = []
    for i in range(0, n, batch):
        b = {k: v[i:i + batch].to(device) for k, v in data.items()}
        res, logit = _outputs(model, b)
        out = corrector_loss(res, logit, b["residual"], b["gate"], b["mask"], lambda_gate)
        for k in sums:
            sums[k] += float(out[k]) * len(logit)
        logits.append(logit)
    g = torch.sigmoid(torch.cat(logits)).cpu() > TAU_REPORT
    y = data["gate"] > 0.5
    tp = int((g & y).sum())
    out = {"val_mse": sums["mse"] / n, "val_bce": sums["bce"] / n, "val_gate_acc": float((g == y).float().mean()),
           "val_gate_precision": tp / max(1, int(g.sum())), "val_gate_recall": tp / max(1, int(y.sum()))}
    out["val_loss"] = out["val_mse"] + lambda_gate * out["val_bce"]
    model.train()
    return out


def residual_stage(data_root, model_config: ResidualConfig | None = None,
                   train_config: ResidualTrainConfig | None = None, force_encoder=None, tasks=None) -> Stage:
    """Stage 3 for the trainer: the corrector over the intervention episodes under `data_root`.
    `force_encoder`: a stage-2 checkpoint directory, "fresh"/None, or a ForceEncoder module (used
    frozen as given)."""
    mc = model_config or ResidualConfig()
    tc = train_config or ResidualTrainConfig()
    mc.validate()
    tc.validate()
    if isinstance(force_encoder, ForceEncoder):
        encoder, wrench_stats = force_encoder.requires_grad_(False).eval(), None
        enc_info = {"source": "module", "weights": weights_id(encoder.state_dict())}
    else:
        encoder, wrench_stats, enc_info = load_force_encoder(force_encoder, mc.force)
    if encoder.config != mc.force:
        mc.force = encoder.config            # the encoder decides c_t's size
    mc.train_encoder = enc_info["source"] == OWN
    skipped: list = []
    train_s, held_s = load_samples(data_root, mc, tasks, tc.heldout_every, skipped)
    n_held = len(held_s.episodes) if held_s else 0
    warn_if_nothing_held_out(n_held, data_root, tc.heldout_every, "fawam collect --interventions")
    normalizer = fit_normalizer(train_s, mc, wrench_stats)
    n_pos = int((train_s.gate > 0.5).sum())
    config = {"stage": STAGE, "model": mc.to_dict(), "train": tc.to_dict(), "force_encoder": enc_info,
              "data": {"root": [str(r) for r in _roots(data_root)], "tasks": sorted({e["task"] for e in train_s.episodes}),
                       "train_episodes": len(train_s.episodes), "heldout_episodes": n_held,
                       "train_samples": len(train_s), "train_intervention_samples": n_pos,
                       "train_seeds": sorted(e["seed"] for e in train_s.episodes),
                       # the teachers (fawam.sim.recovery.operator_id; None: not recorded)
                       "operator_ids": sorted({str(e.get("operator_id")) for e in train_s.episodes}),
                       "skipped_damaged": skipped_damaged(skipped)},
              "norm_names": list(norm_names(mc))}
    torch.manual_seed(tc.seed)
    model = ResidualCorrector(mc, encoder)
    # c_t is computed once per sample where the encoder is frozen: it cannot change during training.
    train_data = TensorSet(normalized_tensors(train_s, normalizer, mc, encoder))
    val = normalized_tensors(held_s, normalizer, mc, encoder) if held_s else None
    batches = BalancedBatches(train_s.gate, tc.per_class, tc.seed, tc.max_steps_per_epoch)
    spe = batches.steps_per_epoch()
    cfg = tc.stage_config(spe)
    info = {"steps_per_epoch": spe, "train_samples": len(train_s), "train_intervention_samples": n_pos,
            "heldout_episodes": n_held, "heldout_samples": len(held_s) if held_s else 0,
            "epochs": tc.epochs, "steps": cfg.steps}
    return Stage(name=STAGE, config=config, train_module=CorrectorTrain(model, tc.lambda_gate), prefix="corrector",
                 frozen={}, train_data=train_data, val_data=TensorSet(val) if val is not None else None,
                 normalizer=normalizer, cfg=cfg, loss_keys=("loss", "mse", "bce"), info=info, batches=batches,
                 evaluate=functools.partial(evaluate, data=val, lambda_gate=tc.lambda_gate), val_keys=VAL_KEYS,
                 resumable=("epochs", "ckpt_every_epochs", "eval_every_epochs"))


def residual_run_stage(opts, progress=None) -> Stage:
    """Stage 3 as `fawam train --stage residual` asks for it (fawam.train.stages.RunOptions): the
    preset's force encoder sizes and epochs, `opts.overrides` ResidualTrainConfig fields, the
    encoder of <out>/action/final unless `opts.force_encoder` names one ("fresh": a new frozen one,
    "own": one trained with the corrector, the default where <out>/action/final does not exist)."""
    from fawam.presets import RESIDUAL_EPOCHS, get_preset, model_preset

    encoder = opts.force_encoder
    if encoder is None:
        default = Path(opts.out) / "action" / "final"
        encoder = str(default) if (default / "config.json").is_file() else OWN
    if encoder == OWN:
        print("fawam train --stage residual: no stage-2 encoder; the corrector trains its own force encoder",
              file=sys.stderr)
    mc = ResidualConfig(variant=opts.variant, force=model_preset(opts.preset).action.force)
    tc = ResidualTrainConfig(**{"epochs": get_preset(RESIDUAL_EPOCHS, opts.preset), **opts.overrides})
    return residual_stage(list(opts.intervention_data), mc, tc, force_encoder=encoder, tasks=opts.tasks)


def train_residual(data_root, out_dir, model_config: ResidualConfig | None = None,
                   train_config: ResidualTrainConfig | None = None, force_encoder=None, tasks=None,
                   resume: bool = True, progress: bool = True) -> dict:
    """Train a corrector on the intervention episodes under `data_root` into the run directory
    `out_dir` (see residual_stage); returns the trainer's summary with the epochs and steps done."""
    t0 = time.perf_counter()
    stage = residual_stage(data_root, model_config, train_config, force_encoder, tasks)
    result = run_stage(stage, out_dir, resume=resume, progress=progress)
    return {**result, "run_dir": str(out_dir), "wall_s": round(time.perf_counter() - t0, 2)}
