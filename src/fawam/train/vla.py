"""The VLA baselines' stage (fawam.models.vla), on the one trainer:

    fawam train --stage vla --vla-force none|forcevla|tavla --preset small --out runs/small

It reads stage 0's autoencoder from <out>/ae/final (or --init) and its latent cache, as the video
stage does: the VLA sees the same latents, windows, seeds, held-out split and normalisation as
FAWAM, and trains with the action stage's budget (TrainPreset.vla). No world model is involved.
The prefix reads the current frame only (the last memory frame of a window, frame t), as pi0
does. The checkpoint (<out>/vla_<force>/final, config "stage": "vla") holds `autoencoder.*`
(frozen) and `vla.*`; fawam.policies.vla_policy.VlaPolicy loads it.
"""

from __future__ import annotations

import torch
import torch.nn as nn

from fawam.models import ConvAutoencoder, Vla
from fawam.policies.checkpoint import weights_id
from fawam.presets import vla_preset
from fawam.train.data import per_sample_draws
from fawam.train.stages import Stage, base_config, latent_windows, load_previous, resolve, stage_episodes


class VlaTrain(nn.Module):
    def __init__(self, vla: Vla):
        super().__init__()
        self.model = vla

    def forward(self, batch):
        m = self.model
        actions = batch["actions"]
        alpha, noise = per_sample_draws(batch["seeds"], ["alpha", (m.config.chunk_len, m.config.z_dim)],
                                        m.config.alpha_dist)
        dev = actions.device
        latents = batch["memory"][:, :, -1]                             # frame t of every view, [B, V, C, h, w]
        return m.loss(actions, latents, batch["task_id"], batch["instr"], batch["proprio"], batch["wrench_window"],
                      batch["future_wrench"], mask=batch["mask"], alpha=alpha.to(dev), noise=noise.to(dev))


def vla_stage(opts, progress=None) -> Stage:
    preset, windows, tp, cfg = resolve(opts)
    model = vla_preset(opts.preset, opts.vla_force, windows)
    train, held, skipped = stage_episodes(opts, windows, model.image_hw)
    ae = ConvAutoencoder(model.autoencoder)
    src, _, _ = load_previous(opts, "ae", preset, windows, {"autoencoder": ae}, ["model.autoencoder"])
    train_data, val_data, normalizer, info = latent_windows(opts, windows, cfg, ae, train, held,
                                                            model.vla.vocab_size, progress)
    torch.manual_seed(cfg.seed)
    vla = Vla(model.vla)
    config = base_config(opts, preset, windows, tp, cfg, train, held, skipped)
    config["model"] = model.to_dict()
    config["sampling"] = {"action_steps": tp.action_steps}
    config["sources"] = {"ae": {"path": str(src), "weights": weights_id(ae.state_dict())}}
    keys = ("loss", "action") + {"none": (), "forcevla": ("balance",), "tavla": ("force",)}[opts.vla_force]
    n_params = sum(p.numel() for p in vla.parameters())
    return Stage(name="vla", config=config, train_module=VlaTrain(vla), prefix="vla", frozen={"autoencoder": ae},
                 train_data=train_data, val_data=val_data, normalizer=normalizer, cfg=cfg, loss_keys=keys,
                 info={**info, "parameters": n_params, "vla_force": opts.vla_force})
