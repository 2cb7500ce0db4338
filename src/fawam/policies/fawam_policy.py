"""FAWAM's policy: image autoencoder + video world model + force-envisioned action decoder, with
normalisation outside the networks (LeRobot's split; SPEC 4-5).

    policy = FawamPolicy.from_pretrained("runs/small/action/final")
    policy.reset()                                    # new episode: clears the K-frame memory
    actions, wrench = policy.predict_chunk(obs)       # [T, 6] target wrist poses, [T, 6] N / N m

`obs` is the env's observation: images {wrist, front, top: [H, W, 3] uint8}, wrench [60, 6]
(filtered, tared), proprio [12], instruction (str). One call = one chunk (1 Hz at T = 30): the
current images are encoded once, pushed into the memory of the last K calls (at the start of an
episode the first frame fills it, as windows clamp at frame 0 in training), the video model runs
once with its future frames at noise (alpha = 0; GE-Act's features) and the decoder integrates
`action_steps` Euler steps reusing those hidden states. Call it once per executed chunk: the
memory frames were spaced one chunk apart in training (WindowConfig.memory_stride).

Outputs are in physical units: the action chunk as absolute target poses (the decoder's delta
representation is added back to the current pose), the wrench chunk as the filtered sensor
wrench predicted at each action's end; `wrench` is None for a decoder trained without "Pre".
Sampling is seeded (`reset(seed)`): the same checkpoint, seed and observations give the same chunk.

Refused with a ValueError naming the input: a malformed observation; images that are neither
uint8 nor float in [0, 1]; a wrench or proprio value more than `input_limit_scales` training
scales from the training centre (Normalizer.check_plausible); a task the checkpoint was not
trained on (its `instructions`); the checks are fawam.policies.observation's. A chunk that comes
out non-finite anyway raises `NonFiniteOutputError`: a NaN chunk is never returned.
"""

from __future__ import annotations

import copy
from collections import deque
from pathlib import Path

import numpy as np
import torch

from fawam.data.instruction import tokenize_instruction
from fawam.data.normalize import DEFAULT_INPUT_LIMIT_SCALES, Normalizer, normalize_latents
from fawam.data.windows import WindowConfig, from_representation
from fawam.models import ActionDiT, ConvAutoencoder, VideoDiT
from fawam.policies.checkpoint import CheckpointMismatchError, load_modules, read_config, read_normalizer
from fawam.policies.observation import PROPRIO_DIM, check_observation, check_policy_setup, require_finite
from fawam.presets import ModelPreset

def check_compatible(preset: ModelPreset, windows: WindowConfig) -> None:
    """The data windows must match the model sizes; raise ValueError naming the fields."""
    preset.validate()
    windows.validate()
    pairs = [("chunk_len", windows.chunk_len, "action.chunk_len", preset.action.chunk_len),
             ("memory_frames", windows.memory_frames, "video.memory_frames", preset.video.memory_frames),
             ("future_frames", windows.future_frames, "video.future_frames", preset.video.future_frames),
             ("wrench_window", windows.wrench_window, "action.force.window", preset.action.force.window),
             ("len(cameras)", len(windows.cameras), "video.num_views", preset.video.num_views),
             ("len(tasks)", len(windows.tasks), "video.num_tasks", preset.video.num_tasks)]
    for wname, wv, mname, mv in pairs:
        if wv != mv:
            raise ValueError(f"windows.{wname} = {wv} but model {mname} = {mv}")
    if preset.action.proprio_dim != PROPRIO_DIM or preset.action.action_dim != 6:
        raise ValueError(f"the action decoder must take proprio [{PROPRIO_DIM}] and output 6-D actions, "
                         f"got proprio_dim {preset.action.proprio_dim}, action_dim {preset.action.action_dim}")


def build_models(preset: ModelPreset) -> dict[str, torch.nn.Module]:
    return {"autoencoder": ConvAutoencoder(preset.autoencoder), "video": VideoDiT(preset.video),
            "action": ActionDiT(preset.action)}


class FawamPolicy:
    def __init__(self, preset: ModelPreset, windows: WindowConfig, normalizer: Normalizer,
                 instructions: dict[str, str], models: dict[str, torch.nn.Module], action_steps: int = 10,
                 seed: int = 0, device: str | torch.device = "cpu",
                 input_limit_scales: float = DEFAULT_INPUT_LIMIT_SCALES):
        check_compatible(preset, windows)
        check_policy_setup(instructions, windows.tasks, normalizer, input_limit_scales)
        self.preset, self.windows, self.normalizer = preset, windows, normalizer
        self.instructions = dict(instructions)
        self.input_limit_scales = float(input_limit_scales)
        self.device = torch.device(device)
        self.autoencoder = models["autoencoder"].to(self.device).eval()
        self.video = models["video"].to(self.device).eval()
        self.action = models["action"].to(self.device).eval()
        self.action_steps = int(action_steps)
        self.seed = int(seed)
        self.reset()

    # ---- loading ---------------------------------------------------------------------------------

    @classmethod
    def from_pretrained(cls, directory, device="cpu", seed: int = 0, action_steps: int | None = None,
                        input_limit_scales: float = DEFAULT_INPUT_LIMIT_SCALES) -> "FawamPolicy":
        directory = Path(directory)
        config = read_config(directory)
        if config.get("stage") != "action":
            raise CheckpointMismatchError(
                f"{directory} is a {config.get('stage')!r}-stage checkpoint; a policy needs the action stage's "
                "(it holds the autoencoder, the video model and the action decoder)")
        try:
            preset = ModelPreset.from_dict(config["model"])
            windows = WindowConfig.from_dict(config["windows"])
            check_compatible(preset, windows)
        except (KeyError, TypeError, ValueError) as e:
            raise CheckpointMismatchError(f"{directory}/config.json does not describe a valid policy: {e}") from e
        normalizer = read_normalizer(directory)
        if normalizer is None:
            raise FileNotFoundError(f"{directory} has no normalizer.json beside the weights")
        models = build_models(preset)
        load_modules(directory, models)            # all or nothing
        steps = action_steps or config.get("sampling", {}).get("action_steps", 10)
        return cls(preset, windows, normalizer, config.get("instructions", {}), models, steps, seed, device,
                   input_limit_scales)

    # ---- episode state -------------------------------------------------------------------------

    def fork(self) -> "FawamPolicy":
        """A policy sharing these networks (never written at inference) with its own episode
        state, reset: one per client of a policy server (fawam.serving), whose memory frames and
        sampler are that client's episode alone."""
        twin = copy.copy(self)
        twin.reset()
        return twin

    def reset(self, seed: int | None = None) -> None:
        """Start an episode: forget the memory frames and re-seed the sampler."""
        if seed is not None:
            self.seed = int(seed)
        self._memory: deque = deque(maxlen=self.windows.memory_frames)
        self._generator = torch.Generator(device="cpu").manual_seed(self.seed)

    # ---- inference -----------------------------------------------------------------------------

    @torch.inference_mode()
    def encode_images(self, images: dict) -> torch.Tensor:
        """{camera: [H, W, 3]} -> normalised latents [V, C, h, w] in the cameras' order."""
        x = torch.stack([torch.as_tensor(np.ascontiguousarray(images[c])) for c in self.windows.cameras])
        x = x.permute(0, 3, 1, 2).to(self.device)                      # [V, 3, H, W]
        return normalize_latents(self.normalizer, self.autoencoder.encode(x))

    @torch.inference_mode()
    def predict_chunk(self, obs) -> tuple[np.ndarray, np.ndarray | None]:
        o = check_observation(obs, self.windows.cameras, self.preset.image_hw, self.windows.wrench_window,
                              self.normalizer, self.input_limit_scales, self.instructions)
        n = self.normalizer
        self._memory.append(self.encode_images(o["images"]))
        frames = list(self._memory)
        frames = [frames[0]] * (self.windows.memory_frames - len(frames)) + frames   # episode start: repeat frame 0
        memory = torch.stack(frames, dim=1)[None]                      # [1, V, K, C, h, w]
        task_id = torch.tensor([self.windows.tasks.index(o["task"])], device=self.device)
        instr = torch.as_tensor(tokenize_instruction(o["instruction"], self.preset.video.vocab_size,
                                                     self.windows.instruction_len))[None].to(self.device)
        V, K, C, h, w = memory.shape[1:]
        g = self._generator
        future_noise = torch.randn((1, V, self.windows.future_frames, C, h, w), generator=g).to(self.device)
        hidden = self.video.hidden_states(memory, task_id, instr, future_noisy=future_noise,
                                          alpha=torch.zeros(1, device=self.device))
        wrench = torch.as_tensor(n.normalize("wrench", o["wrench"].astype(np.float64)), dtype=torch.float32)[None]
        proprio = torch.as_tensor(n.normalize("proprio", o["proprio"].astype(np.float64)), dtype=torch.float32)[None]
        cfg = self.preset.action
        noise = torch.randn((1, cfg.chunk_len, cfg.z_dim), generator=g).to(self.device)
        actions, wrench_pred = self.action.sample(hidden, proprio.to(self.device), wrench.to(self.device),
                                                  steps=self.action_steps, noise=noise)
        actions = n.unnormalize("action", actions[0].double().cpu().numpy())
        actions = from_representation(actions, o["proprio"][:6], self.windows.action_repr)
        if wrench_pred is not None:
            wrench_pred = n.unnormalize("wrench", wrench_pred[0].double().cpu().numpy())
        return require_finite(actions, "action chunk"), require_finite(wrench_pred, "wrench chunk")
