"""The one registry of presets: `tiny` (tests, minutes), `small` (the whole reproduction on
2 CPU cores), `paper` (the paper's scale, GPU). Each part of the system reads its section."""

from __future__ import annotations

from dataclasses import dataclass

PRESET_NAMES = ("tiny", "small", "paper")


@dataclass(frozen=True)
class CollectPreset:
    demos_per_task: int
    image_width: int
    image_height: int
    first_seed: int = 0          # demonstration seeds: first_seed .. first_seed + demos - 1


COLLECT_PRESETS = {
    "tiny": CollectPreset(demos_per_task=3, image_width=128, image_height=96),
    "small": CollectPreset(demos_per_task=90, image_width=128, image_height=96),
    "paper": CollectPreset(demos_per_task=90, image_width=256, image_height=192),
}

# Evaluation seeds start far above any training seed so the two never overlap.
EVAL_FIRST_SEED = 1_000_000


def get_preset(table: dict, name: str):
    if name not in table:
        raise ValueError(f"unknown preset {name!r}; valid presets: {list(table)}")
    return table[name]
