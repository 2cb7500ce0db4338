"""Stage 0: image backbone that maps RGB frames to the latents the video DiT works in.

GE (and the paper) use a frozen pretrained video VAE; none can be downloaded here (SPEC 5), so we
train a small convolutional autoencoder on the suite's images and cache its latents. Everything
downstream depends only on `ImageBackbone`, so a pretrained VAE can replace it.

Latents are not standardised here: like normalisation of actions, latent mean/std are data
statistics, computed after stage 0 and saved beside the checkpoint (SPEC 4).
"""

from abc import ABC, abstractmethod
from dataclasses import dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F


#################################################################################
#                                  Interface                                    #
#################################################################################

class ImageBackbone(nn.Module, ABC):
    """images [B, 3, H, W] (uint8 in [0, 255] or float in [0, 1]) <-> latents [B, C, h, w]."""

    @abstractmethod
    def encode(self, images):
        ...

    @abstractmethod
    def decode(self, latents):
        """-> images, float in [0, 1], [B, 3, H, W]."""

    @abstractmethod
    def latent_shape(self, height, width):
        """-> (C, h, w) of the latent of one H x W image."""


def to_signed_unit(images):
    """uint8 [0, 255] or float [0, 1] -> float [-1, 1], the range the networks see."""
    if images.dtype == torch.uint8:
        return images.float() / 127.5 - 1.0
    return images.float() * 2.0 - 1.0


#################################################################################
#                               Convolutional parts                             #
#################################################################################

def _norm(channels):
    return nn.GroupNorm(min(8, channels), channels)


class ResBlock(nn.Module):
    def __init__(self, channels):
        super().__init__()
        self.block = nn.Sequential(
            _norm(channels), nn.SiLU(), nn.Conv2d(channels, channels, 3, padding=1),
            _norm(channels), nn.SiLU(), nn.Conv2d(channels, channels, 3, padding=1),
        )

    def forward(self, x):
        return x + self.block(x)


@dataclass
class AutoencoderConfig:
    latent_channels: int = 8
    channels: tuple = (16, 32, 64)   # one stride-2 stage per entry: 3 entries = 8x downsampling
    l1_weight: float = 0.0           # optional small L1 term beside the MSE (sharper edges)


class ConvAutoencoder(ImageBackbone):
    def __init__(self, config: AutoencoderConfig):
        super().__init__()
        self.config = config
        ch = list(config.channels)
        self.downsample = 2 ** len(ch)

        enc = [nn.Conv2d(3, ch[0], 3, padding=1)]
        c_in = ch[0]
        for c in ch:                                  # each stage halves H and W
            enc += [nn.Conv2d(c_in, c, 3, stride=2, padding=1), ResBlock(c)]
            c_in = c
        enc += [_norm(c_in), nn.SiLU(), nn.Conv2d(c_in, config.latent_channels, 1)]
        self.encoder = nn.Sequential(*enc)

        dec = [nn.Conv2d(config.latent_channels, ch[-1], 3, padding=1), ResBlock(ch[-1])]
        c_in = ch[-1]
        for c in reversed(ch):                        # each stage doubles H and W
            dec += [nn.Upsample(scale_factor=2, mode="nearest"), nn.Conv2d(c_in, c, 3, padding=1), ResBlock(c)]
            c_in = c
        dec += [_norm(c_in), nn.SiLU(), nn.Conv2d(c_in, 3, 3, padding=1)]
        self.decoder = nn.Sequential(*dec)
        self.initialize_weights()

    def initialize_weights(self):
        # Convs keep PyTorch's default init. Zero the last conv of every residual branch so each
        # ResBlock starts as the identity (the same trick as AdaLN-Zero, for conv nets).
        for m in self.modules():
            if isinstance(m, ResBlock):
                nn.init.zeros_(m.block[-1].weight)
                nn.init.zeros_(m.block[-1].bias)

    def latent_shape(self, height, width):
        if height % self.downsample or width % self.downsample:
            raise ValueError(f"image {height}x{width} not divisible by the {self.downsample}x downsampling")
        return (self.config.latent_channels, height // self.downsample, width // self.downsample)

    def encode(self, images):                                           # [B, 3, H, W] -> [B, C, h, w]
        self.latent_shape(*images.shape[-2:])
        return self.encoder(to_signed_unit(images))

    def decode_signed(self, latents):                                   # -> [B, 3, H, W] in ~[-1, 1]
        return self.decoder(latents)

    def decode(self, latents):                                          # -> [B, 3, H, W] in [0, 1]
        return ((self.decode_signed(latents) + 1.0) / 2.0).clamp(0.0, 1.0)

    def loss(self, images):
        """Reconstruction loss in [-1, 1] space: MSE (+ l1_weight * L1)."""
        target = to_signed_unit(images)
        recon = self.decode_signed(self.encoder(target))
        loss = F.mse_loss(recon, target)
        if self.config.l1_weight > 0:
            loss = loss + self.config.l1_weight * F.l1_loss(recon, target)
        return loss
