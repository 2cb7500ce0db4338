"""The dataset card (README.md) of an exported LeRobot dataset: what the numbers mean.

A force/torque stream is only usable with its units, its frame and sign convention, and what was
done to it (taring, filtering); the card states them, with the rule that rebuilds the model's
60-sample wrench window from the frame rows.
"""

from __future__ import annotations

import json
from pathlib import Path

from fawam.signal import FILTER_CUTOFF_HZ, FILTER_ORDER


def _first_meta(paths: list) -> dict:
    return json.loads((Path(paths[0]) / "meta.json").read_text()) if paths else {}


VIDEO_NOTES = {"libx264rgb": "H.264 4:4:4 RGB, crf 0: lossless, decoded pixels equal the recorded ones",
               "libx264": "H.264 yuv420p, crf 18: lossy, chroma subsampling blurs sharp colour edges"}


ROBOTS = {"fawam_sim_fr3": "a simulated Franka FR3 arm holding the tool behind a wrist F/T sensor, Cartesian "
                           "impedance as joint torques (MuJoCo, suite v1)",
          "fawam_sim_floating_tool": "a simulated floating 6-DoF tool under an ideal Cartesian impedance (MuJoCo, "
                                     "suite v0)"}


def dataset_card(info: dict, instructions: list[str], paths: list, codec: str) -> str:
    feats = info["features"]
    rows = "\n".join(f"| `{k}` | {f['dtype']} | {f['shape']} | {_names(f.get('names'))} |" for k, f in feats.items())
    fps, meta = info["fps"], _first_meta(paths)
    tasks = "\n".join(f"- {t}" for t in instructions)
    return f"""---
license: apache-2.0
task_categories: [robotics]
tags: [LeRobot, fawam, force-torque, contact-rich]
configs:
- config_name: default
  data_files: data/*/*.parquet
---

# FAWAM episodes (LeRobot {info['codebase_version']})

{info['total_episodes']} episodes, {info['total_frames']} frames at {fps} Hz, exported from a fawam
episode store by `fawam export-lerobot` (the first episode was recorded with fawam
{meta.get('provenance', {}).get('fawam_version', '?')} at commit {meta.get('provenance', {}).get('git_commit')}; each
episode's own provenance is in its `fawam/meta`). Robot: `{info['robot_type']}`, {ROBOTS.get(info['robot_type'], 'as named')}.

Tasks (instructions, `meta/tasks.parquet`):
{tasks}

## Features

| key | dtype | shape | names |
|---|---|---|---|
{rows}

## Units and frames

- `observation.state`: wrist pose `x y z` (m, world frame) and `rx ry rz` (rad, XYZ hinge angles,
  R = Rx Ry Rz), then their rates (m/s, rad/s).
- `action`: the target wrist pose `x y z rx ry rz` (m, rad, world frame) applied after the
  observation of the same frame and held for one 1/{fps} s step.
- `observation.wrench` (N for fx fy fz, N m for tx ty tz): the wrist force/torque sensor's reading,
  in the sensor (wrist) frame, as the wrench **the environment applies to the tool** (pressing down
  on a table reads +fz in a tool frame whose z points up). Tared: the mean of 0.1 s of free-air
  samples at episode start is subtracted (the offset is `wrench_tare_offset` in `fawam/meta`).
  Filtered: a causal {FILTER_ORDER}nd-order Butterworth low-pass at {FILTER_CUTOFF_HZ:g} Hz run at 120 Hz
  from a zero state at the first sample (`scipy.signal.sosfilt`, fawam.signal.WrenchFilter).
- `observation.wrench_raw`: the same samples untared and unfiltered (bias, drift and noise in).
- `fawam.wrench.t_s`: their times (s, simulation clock); `fawam.t_s`: the frame's own time. Only
  what a policy may consume is under `observation.` (LeRobot's policies take all of it as input).

## 120 Hz inside 30 Hz rows

Each frame row holds the wrench samples measured since the previous frame, up to and including
its own observation time, newest last: `fawam.wrench.count` of them (4 in every frame but
the first, which has none), right-aligned in the `[4, 6]` block with zeros before them. The
model's 60-sample (0.5 s) filtered window at frame k is therefore the concatenation of the blocks
of frames k-14 .. k (zeros before the episode), exactly what the simulator observed. The samples
measured during the last frame's action belong to no observation; they are in the episode's row of
`meta/episodes` (`fawam/wrench_after_last/<stream>`).

## Episodes

`meta/episodes` also carries `fawam/task`, `seed`, `success`, `variation` (JSON) and `fawam/meta`
(the episode's full metadata, JSON). Seeds ending in 9 are fawam's held-out episodes.

## Videos

One mp4 per camera per file, episodes back to back, encoded with `{codec}`
({VIDEO_NOTES[codec]}). `fawam import-lerobot` reads this dataset back into an episode store.
"""


def _names(names) -> str:
    if isinstance(names, dict):
        return "; ".join(f"{k}: {' '.join(map(str, v))}" for k, v in names.items())
    return " ".join(map(str, names)) if names else ""
