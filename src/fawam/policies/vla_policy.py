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

from pathlib import Path

import numpy as np
import torch

from fawam.data.instruction import tokenize_instruction
from fawam.data.normalize import DEFAULT_INPUT_LIMIT_SCALES, Normalizer, normalize_latents
from fawam.data.windows import WindowConfig, from_representation
from fawam.models import ConvAutoencoder, Vla
from fawam.policies.checkpoint import CheckpointMismatchError, load_modules, read_config, read_normalizer
from fawam.policies.observation import PROPRIO_DIM, check_observation, check_policy_setup, require_finite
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


class VlaPolicy:
    def __init__(self, preset: VlaPreset, windows: WindowConfig, normalizer: Normalizer, instructions: dict[str, str],
                 models: dict[str, torch.nn.Module], action_steps: int = 10, seed: int = 0,
                 device: str | torch.device = "cpu", input_limit_scales: float = DEFAULT_INPUT_LIMIT_SCALES):
        check_fits(preset, windows)
        check_policy_setup(instructions, windows.tasks, normalizer, input_limit_scales)
        self.preset, self.windows, self.normalizer = preset, windows, normalizer
        self.instructions = dict(instructions)
        self.input_limit_scales = float(input_limit_scales)
        self.device = torch.device(device)
        self.autoencoder = models["autoencoder"].to(self.device).eval()
        self.vla = models["vla"].to(self.device).eval()
        self.action_steps = int(action_steps)
        self.seed = int(seed)
        self.reset()

    @classmethod
    def from_pretrained(cls, directory, device="cpu", seed: int = 0, action_steps: int | None = None,
                        input_limit_scales: float = DEFAULT_INPUT_LIMIT_SCALES) -> "VlaPolicy":
        directory = Path(directory)
        config = read_config(directory)
        if config.get("stage") != "vla":
            raise CheckpointMismatchError(f"{directory} is a {config.get('stage')!r}-stage checkpoint, not a VLA's "
                                          "(`fawam train --stage vla`)")
        try:
            preset = VlaPreset.from_dict(config["model"])
            windows = WindowConfig.from_dict(config["windows"])
            check_fits(preset, windows)
        except (KeyError, TypeError, ValueError) as e:
            raise CheckpointMismatchError(f"{directory}/config.json does not describe a valid VLA: {e}") from e
        normalizer = read_normalizer(directory)
        if normalizer is None:
            raise FileNotFoundError(f"{directory} has no normalizer.json beside the weights")
        models = {"autoencoder": ConvAutoencoder(preset.autoencoder), "vla": Vla(preset.vla)}
        load_modules(directory, models)            # all or nothing
        steps = action_steps or config.get("sampling", {}).get("action_steps", 10)
        return cls(preset, windows, normalizer, config.get("instructions", {}), models, steps, seed, device,
                   input_limit_scales)

    def reset(self, seed: int | None = None) -> None:
        """Start an episode: re-seed the sampler (the VLA keeps no memory across chunks)."""
        if seed is not None:
            self.seed = int(seed)
        self._generator = torch.Generator(device="cpu").manual_seed(self.seed)

    @torch.inference_mode()
    def predict_chunk(self, obs) -> tuple[np.ndarray, np.ndarray | None]:
        o = check_observation(obs, self.windows.cameras, self.preset.image_hw, self.windows.wrench_window,
                              self.normalizer, self.input_limit_scales, self.instructions)
        n, c, dev = self.normalizer, self.preset.vla, self.device
        x = torch.stack([torch.as_tensor(np.ascontiguousarray(o["images"][cam])) for cam in self.windows.cameras])
        latents = normalize_latents(n, self.autoencoder.encode(x.permute(0, 3, 1, 2).to(dev)))[None]   # [1, V, C, h, w]
        task_id = torch.tensor([self.windows.tasks.index(o["task"])], device=dev)
        instr = torch.as_tensor(tokenize_instruction(o["instruction"], c.vocab_size, c.instruction_len))[None].to(dev)
        proprio, wrench = (torch.as_tensor(n.normalize(k, o[k].astype(np.float64)), dtype=torch.float32)[None].to(dev)
                           for k in ("proprio", "wrench"))
        noise = torch.randn((1, c.chunk_len, c.z_dim), generator=self._generator).to(dev)
        actions, wrench = self.vla.sample(latents, task_id, instr, proprio, wrench, steps=self.action_steps,
                                          noise=noise)
        actions = n.unnormalize("action", actions[0].double().cpu().numpy())
        actions = from_representation(actions, o["proprio"][:6], self.windows.action_repr)
        if wrench is not None:
            wrench = n.unnormalize("wrench", wrench[0].double().cpu().numpy())
        return require_finite(actions, "action chunk"), require_finite(wrench, "wrench chunk")
