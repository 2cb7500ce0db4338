"""The VLA baselines as chunk policies (fawam.models.vla; trained by `fawam train --stage vla`).

    policy = VlaPolicy.from_pretrained("runs/small/vla_forcevla/final")
    policy.reset(seed=0)
    actions, wrench = policy.predict_chunk(obs)      # [T, 6] target wrist poses, [T, 6] N / N m or None

The same observation as FawamPolicy, refused on the same grounds (fawam.policies.observation).
One call = one chunk: the current images are encoded by the frozen stage-0 autoencoder and
normalised, the prefix runs once, the expert integrates `action_steps` Euler steps. There is no
memory across calls (pi0 reads the current frame), so `reset` only re-seeds the sampler: the
same checkpoint, seed and observations give the same chunk. Outputs are in physical units, as
FawamPolicy's: absolute target poses and, for TA-VLA, the predicted filtered wrench (None for the
other variants).
"""

from __future__ import annotations

import numpy as np
import torch

from fawam.data.windows import WindowConfig
from fawam.models import ConvAutoencoder, Vla
from fawam.policies.base import ChunkPolicy
from fawam.policies.observation import PROPRIO_DIM
from fawam.presets import VlaPreset


def check_fits(preset: VlaPreset, windows: WindowConfig) -> None:
    """The windows must match the VLA's sizes; raise ValueError naming the fields."""
    windows.validate()
    c = preset.vla
    pairs = [("chunk_len", windows.chunk_len, c.chunk_len), ("wrench_window", windows.wrench_window, c.wrench_window),
             ("len(cameras)", len(windows.cameras), c.num_views), ("len(tasks)", len(windows.tasks), c.num_tasks),
             ("instruction_len", windows.instruction_len, c.instruction_len)]
    for name, wv, mv in pairs:
        if wv != mv:
            raise ValueError(f"windows.{name} = {wv} but the VLA's is {mv}")
    if c.proprio_dim != PROPRIO_DIM or c.action_dim != 6:
        raise ValueError(f"the VLA must take proprio [{PROPRIO_DIM}] and output 6-D actions")


def build_models(preset: VlaPreset) -> dict[str, torch.nn.Module]:
    return {"autoencoder": ConvAutoencoder(preset.autoencoder), "vla": Vla(preset.vla)}


class VlaPolicy(ChunkPolicy):
    policy_type = "vla"
    stage = "vla"
    stage_hint = ", not a VLA's (`fawam train --stage vla`)"
    preset_type = VlaPreset
    module_names = ("autoencoder", "vla")
    described = "VLA"
    check_fits = staticmethod(check_fits)
    build_models = staticmethod(build_models)

    @property
    def predicts_wrench(self) -> bool:
        return bool(self.preset.vla.predict_wrench)       # TA-VLA-style: its chunk carries the wrench

    @torch.inference_mode()
    def predict_chunk(self, obs) -> tuple[np.ndarray, np.ndarray | None]:
        o = self.check(obs)
        c = self.preset.vla
        latents = self.encode_images(o["images"])[None]                # [1, V, C, h, w]
        task_id, instr = self.task_inputs(o, c.vocab_size)
        proprio, wrench = self.normalized(o, "proprio"), self.normalized(o, "wrench")
        noise = torch.randn((1, c.chunk_len, c.z_dim), generator=self._generator).to(self.device)
        actions, wrench = self.vla.sample(latents, task_id, instr, proprio, wrench, steps=self.action_steps,
                                          noise=noise)
        return self.physical(o, actions, wrench)
