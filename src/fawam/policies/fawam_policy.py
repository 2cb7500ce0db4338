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

from collections import deque

import numpy as np
import torch

from fawam.data.windows import WindowConfig
from fawam.models import ActionDiT, ConvAutoencoder, VideoDiT
from fawam.policies.base import ChunkPolicy
from fawam.policies.observation import PROPRIO_DIM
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


class FawamPolicy(ChunkPolicy):
    policy_type = "fawam"
    stage = "action"
    stage_hint = ("; a policy needs the action stage's (it holds the autoencoder, the video model and the "
                  "action decoder)")
    preset_type = ModelPreset
    module_names = ("autoencoder", "video", "action")
    check_fits = staticmethod(check_compatible)
    build_models = staticmethod(build_models)

    @property
    def predicts_wrench(self) -> bool:
        return bool(self.preset.action.predict_wrench)

    def reset(self, seed: int | None = None) -> None:
        """Start an episode: forget the memory frames and re-seed the sampler."""
        super().reset(seed)
        self._memory: deque = deque(maxlen=self.windows.memory_frames)

    @torch.inference_mode()
    def predict_chunk(self, obs) -> tuple[np.ndarray, np.ndarray | None]:
        o = self.check(obs)
        self._memory.append(self.encode_images(o["images"]))
        frames = list(self._memory)
        frames = [frames[0]] * (self.windows.memory_frames - len(frames)) + frames   # episode start: repeat frame 0
        memory = torch.stack(frames, dim=1)[None]                      # [1, V, K, C, h, w]
        task_id, instr = self.task_inputs(o, self.preset.video.vocab_size)
        V, K, C, h, w = memory.shape[1:]
        g = self._generator
        future_noise = torch.randn((1, V, self.windows.future_frames, C, h, w), generator=g).to(self.device)
        hidden = self.video.hidden_states(memory, task_id, instr, future_noisy=future_noise,
                                          alpha=torch.zeros(1, device=self.device))
        cfg = self.preset.action
        noise = torch.randn((1, cfg.chunk_len, cfg.z_dim), generator=g).to(self.device)
        actions, wrench = self.action.sample(hidden, self.normalized(o, "proprio"), self.normalized(o, "wrench"),
                                             steps=self.action_steps, noise=noise)
        return self.physical(o, actions, wrench)
