"""FAWAM's networks, pure PyTorch: they know nothing of simulation or data (STYLE, floors).

autoencoder  stage 0 image backbone (ImageBackbone interface, ConvAutoencoder)
video_dit    stage 1 latent video world model
force        force encoder Enc_f (wrench window -> c_t)
action_dit   stage 2 force-envisioned action decoder
flow         flow matching: interpolation, velocity target, loss, Euler sampler
layers       AdaLN-Zero DiT block and embeddings shared by the DiTs
vla          baselines: a pi-style VLA (no world model) and its ForceVLA / TA-VLA variants
"""

from .action_dit import ActionDiT, ActionDiTConfig
from .autoencoder import AutoencoderConfig, ConvAutoencoder, ImageBackbone
from .force import ForceEncoder, ForceEncoderConfig
from .video_dit import VideoDiT, VideoDiTConfig
from .vla import Vla, VlaConfig

__all__ = [
    "ActionDiT", "ActionDiTConfig", "AutoencoderConfig", "ConvAutoencoder", "ImageBackbone",
    "ForceEncoder", "ForceEncoderConfig",
    "VideoDiT", "VideoDiTConfig", "Vla", "VlaConfig",
]
