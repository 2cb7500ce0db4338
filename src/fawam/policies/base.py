"""What every learned chunk policy shares (LeRobot's PreTrainedPolicy): construction checks,
`from_pretrained`, `reset` / `fork`, the observation checks, image encoding and un-normalising.

A policy type is one subclass naming

    policy_type     what its checkpoints record as config.json's "policy_type" (fawam.policies.load
                    maps it back to the class)
    stage           the training stage whose checkpoint it loads; `stage_hint` ends the message
                    refusing another stage's
    preset_type     the model preset config.json's "model" holds (ModelPreset, VlaPreset)
    module_names    its networks, each an attribute named as its checkpoint prefix
    check_fits      (preset, windows) -> None, a ValueError naming what does not fit
    build_models    preset -> fresh networks {prefix: module}

and its `predict_chunk(obs) -> (actions [T, 6], wrench [T, 6] or None)` in physical units, with
`predicts_wrench` saying which.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Callable, ClassVar

import numpy as np
import torch

from fawam.data.instruction import tokenize_instruction
from fawam.data.normalize import DEFAULT_INPUT_LIMIT_SCALES, Normalizer, normalize_latents
from fawam.data.windows import WindowConfig, from_representation
from fawam.policies.checkpoint import CheckpointMismatchError, load_modules, read_config, read_normalizer
from fawam.policies.observation import check_observation, check_policy_setup, require_finite


class ChunkPolicy:
    policy_type: ClassVar[str]
    stage: ClassVar[str]
    stage_hint: ClassVar[str]
    preset_type: ClassVar[type]
    module_names: ClassVar[tuple[str, ...]]
    described: ClassVar[str] = "policy"          # "... does not describe a valid <described>"
    check_fits: ClassVar[Callable]
    build_models: ClassVar[Callable]

    def __init__(self, preset, windows: WindowConfig, normalizer: Normalizer, instructions: dict[str, str],
                 models: dict[str, torch.nn.Module], action_steps: int = 10, seed: int = 0,
                 device: str | torch.device = "cpu", input_limit_scales: float = DEFAULT_INPUT_LIMIT_SCALES):
        self.check_fits(preset, windows)
        check_policy_setup(instructions, windows.tasks, normalizer, input_limit_scales)
        self.preset, self.windows, self.normalizer = preset, windows, normalizer
        self.instructions = dict(instructions)
        self.input_limit_scales = float(input_limit_scales)
        self.device = torch.device(device)
        for name in self.module_names:
            setattr(self, name, models[name].to(self.device).eval())
        self.action_steps = int(action_steps)
        self.seed = int(seed)
        self.reset()

    # ---- loading ---------------------------------------------------------------------------------

    @classmethod
    def from_pretrained(cls, directory, device="cpu", seed: int = 0, action_steps: int | None = None,
                        input_limit_scales: float = DEFAULT_INPUT_LIMIT_SCALES):
        directory = Path(directory)
        config = read_config(directory)
        if config.get("stage") != cls.stage:
            raise CheckpointMismatchError(f"{directory} is a {config.get('stage')!r}-stage checkpoint{cls.stage_hint}")
        try:
            preset = cls.preset_type.from_dict(config["model"])
            windows = WindowConfig.from_dict(config["windows"])
            cls.check_fits(preset, windows)
        except (KeyError, TypeError, ValueError) as e:
            raise CheckpointMismatchError(
                f"{directory}/config.json does not describe a valid {cls.described}: {e}") from e
        normalizer = read_normalizer(directory)
        if normalizer is None:
            raise FileNotFoundError(f"{directory} has no normalizer.json beside the weights")
        models = cls.build_models(preset)
        load_modules(directory, models)            # all or nothing
        steps = action_steps or config.get("sampling", {}).get("action_steps", 10)
        return cls(preset, windows, normalizer, config.get("instructions", {}), models, steps, seed, device,
                   input_limit_scales)

    # ---- episode state -------------------------------------------------------------------------

    def fork(self):
        """A policy sharing these networks (never written at inference) with its own episode
        state, reset: one per client of a policy server (fawam.serving), whose episode state and
        sampler are that client's alone."""
        twin = copy.copy(self)
        twin.reset()
        return twin

    def reset(self, seed: int | None = None) -> None:
        """Start an episode: re-seed the sampler (a policy keeping memory across chunks forgets it too)."""
        if seed is not None:
            self.seed = int(seed)
        self._generator = torch.Generator(device="cpu").manual_seed(self.seed)

    # ---- what predict_chunk shares ---------------------------------------------------------------

    def check(self, obs) -> dict:
        """The observation, checked (fawam.policies.observation) and with its task."""
        return check_observation(obs, self.windows.cameras, self.preset.image_hw, self.windows.wrench_window,
                                 self.normalizer, self.input_limit_scales, self.instructions)

    @torch.inference_mode()
    def encode_images(self, images: dict) -> torch.Tensor:
        """{camera: [H, W, 3]} -> normalised latents [V, C, h, w] in the cameras' order."""
        x = torch.stack([torch.as_tensor(np.ascontiguousarray(images[c])) for c in self.windows.cameras])
        x = x.permute(0, 3, 1, 2).to(self.device)                      # [V, 3, H, W]
        return normalize_latents(self.normalizer, self.autoencoder.encode(x))

    def task_inputs(self, o: dict, vocab_size: int) -> tuple[torch.Tensor, torch.Tensor]:
        """(task id [1], instruction tokens [1, L]) of a checked observation, on the device."""
        task_id = torch.tensor([self.windows.tasks.index(o["task"])], device=self.device)
        instr = torch.as_tensor(tokenize_instruction(o["instruction"], vocab_size, self.windows.instruction_len))
        return task_id, instr[None].to(self.device)

    def normalized(self, o: dict, key: str) -> torch.Tensor:
        """A checked observation's `proprio` or `wrench`, normalised, [1, ...] float32 on the device."""
        x = self.normalizer.normalize(key, o[key].astype(np.float64))
        return torch.as_tensor(x, dtype=torch.float32)[None].to(self.device)

    def physical(self, o: dict, actions: torch.Tensor, wrench: torch.Tensor | None):
        """The networks' chunk [1, T, 6] (and wrench chunk or None) in physical units: absolute
        target poses from the current pose, the filtered wrench; a non-finite one refused."""
        n = self.normalizer
        actions = n.unnormalize("action", actions[0].double().cpu().numpy())
        actions = from_representation(actions, o["proprio"][:6], self.windows.action_repr)
        if wrench is not None:
            wrench = n.unnormalize("wrench", wrench[0].double().cpu().numpy())
        return require_finite(actions, "action chunk"), require_finite(wrench, "wrench chunk")
