"""The recorder: a rollout's control steps -> one episode dict for the store (fawam.data.store).

It sits on the rollout's `on_step` hook, so demonstrations, intervention episodes and any other
rollout are recorded the same way: 30 Hz frames stamped with their observation's time, the
120 Hz wrench samples measured between them, extra per-frame streams by name.
"""

from __future__ import annotations

import numpy as np

from fawam.suite import CONTACT_THRESHOLD_N, CONTROL_HZ, WRENCH_PER_CONTROL


class Recorder:
    """Builds an episode dict from a rollout's `on_step(obs_before, action, info_after)` calls.

    The first call (obs=None, action=None, reset info) starts the episode. Each later call adds
    one 30 Hz frame (the observation the action was chosen from, stamped with that observation's
    time, and the action as applied, i.e. clipped to the workspace) and the 120 Hz wrench
    samples measured during that step. A terminal step that ended early carries fewer than 4
    samples (unfilled slots have t_s = 0); only measured samples are kept. Extra per-frame
    streams (intervention data) are keyword arguments, the same names every frame:
    `rec(obs, action, info, base_action=..., corrected_action=..., gate=...)`.

    `env` (optional, read duck-typed: the data layer does not import the simulator) supplies
    the task, instruction, sim config, tare offset, action clipping and frame rate; `seed`,
    `mode` (expert mode), `index` and `meta` go into meta.json. The wrench rate is the number
    of wrench samples per step times the frame rate unless `wrench_hz` is given.
    """

    WRENCH_KEYS = (("wrench_raw", "raw"), ("wrench_filtered", "filtered"), ("contact_force_n", "contact_force_n"))

    def __init__(self, env=None, seed: int | None = None, mode: str | None = None, index: int = 0,
                 meta: dict | None = None, clip_action=None, frame_hz: float | None = None,
                 wrench_hz: float | None = None):
        self.env = getattr(env, "unwrapped", env)
        self.clip_action = clip_action or getattr(self.env, "clip_action", None)
        fps = (getattr(self.env, "metadata", None) or {}).get("render_fps")
        self.frame_hz = float(frame_hz or fps or CONTROL_HZ)
        self.wrench_hz = wrench_hz
        self.meta = {"episode_index": int(index), **({"seed": int(seed)} if seed is not None else {}),
                     **({"expert_mode": mode} if mode is not None else {}), **(meta or {})}
        self.reset_info: dict | None = None
        self.last_info: dict | None = None

    def __call__(self, obs: dict | None, action, info: dict, **extra) -> None:
        if obs is None:
            self.reset_info, self.last_info = info, info
            self._frame_t = float(info["t_s"])
            self._last_wrench_t = float(info["t_s"])
            self._frames: dict[str, list] = {}
            self._wrench: dict[str, list] = {"t_s": [], "raw": [], "filtered": [], "contact_force_n": []}
            self._ticks_per_step = len(info.get("wrench_t_s", ())) or None
            return
        if self.reset_info is None:
            raise RuntimeError("Recorder: the first call must be the reset call on_step(None, None, info)")
        a = np.asarray(action, dtype=np.float64)
        clipped = False
        if self.clip_action is not None:
            a_applied, clipped = self.clip_action(a)
            a = np.asarray(a_applied, dtype=np.float64)
        row = {"t_s": self._frame_t, "proprio": np.asarray(obs["proprio"]).copy(), "action": a,
               "action_clipped": bool(clipped), "progress": float(info.get("progress", np.nan))}
        for cam, img in (obs.get("images") or {}).items():
            row[f"image.{cam}"] = np.array(img, dtype=np.uint8, copy=True)
        for k, v in extra.items():
            row[k] = np.asarray(v).copy()
        if self._frames and set(row) != set(self._frames):
            raise ValueError(f"Recorder: frame streams changed from {sorted(self._frames)} to {sorted(row)}")
        for k, v in row.items():
            self._frames.setdefault(k, []).append(v)
        t = np.asarray(info["wrench_t_s"], dtype=np.float64)
        keep = t > self._last_wrench_t  # measured samples of this step only
        self._wrench["t_s"].append(t[keep])
        for src, dst in self.WRENCH_KEYS:
            self._wrench[dst].append(np.asarray(info[src], dtype=np.float64)[keep])
        if keep.any():
            self._last_wrench_t = float(t[keep][-1])
        self._ticks_per_step = self._ticks_per_step or len(t)
        self._frame_t = float(info["t_s"])
        self.last_info = info

    on_step = __call__

    @property
    def num_frames(self) -> int:
        return len(self._frames.get("t_s", [])) if self.reset_info is not None else 0

    def _env_meta(self) -> dict:
        e = self.env
        if e is None:
            return {}
        out = {}
        for key, attr in (("task", "task_name"), ("instruction", "instruction")):
            if getattr(e, attr, None):
                out[key] = getattr(e, attr)
        if hasattr(getattr(e, "config", None), "to_dict"):
            out["sim_config"] = e.config.to_dict()
        if getattr(getattr(e, "tare", None), "offset", None) is not None:
            out["wrench_tare_offset"] = np.asarray(e.tare.offset, dtype=np.float64).tolist()  # raw - offset = tared
        out["contact_threshold_n"] = CONTACT_THRESHOLD_N
        return out

    def episode(self, meta: dict | None = None) -> dict:
        """The episode dict for `write_episode`. Outcome fields (success, failure_reason,
        duration_s, variation, perturbation) come from the rollout's infos; env-derived fields,
        then the constructor's, then `meta` override one another in that order."""
        if self.num_frames == 0:
            raise ValueError("Recorder: no frames recorded")
        frames = {k: np.stack(v) if isinstance(v[0], np.ndarray) else np.asarray(v) for k, v in self._frames.items()}
        frames["progress"] = frames["progress"].astype(np.float32)
        wrench = {k: np.concatenate(v) for k, v in self._wrench.items()}
        last, first = self.last_info, self.reset_info
        cams = [k.split(".", 1)[1] for k in frames if k.startswith("image.")]
        wrench_hz = float(self.wrench_hz or self.frame_hz * (self._ticks_per_step or WRENCH_PER_CONTROL))
        rates = {"wrench": wrench_hz, "frames": self.frame_hz}
        out_meta = {
            "kind": "demonstration",
            "success": bool(last.get("success", False)),
            "failure_reason": last.get("failure_reason"),
            "duration_s": float(last["t_s"]) - float(first["t_s"]),
            "time_to_success_s": (None if last.get("success_t_s") is None
                                  else float(last["success_t_s"]) - float(first["t_s"])),
            "final_progress": float(last.get("progress", np.nan)),
            "max_contact_force_n": float(np.max(wrench["contact_force_n"])) if len(wrench["t_s"]) else 0.0,
            "variation": dict(first.get("variation") or {}),
            **({"hidden": dict(first["hidden"])} if first.get("hidden") else {}),
            "perturbation": dict(first["perturbation"]) if first.get("perturbation") else None,
            "num_frames": int(len(frames["t_s"])),
            "num_wrench": int(len(wrench["t_s"])),
            "rates_hz": rates,
            "cameras": cams,
        }
        if cams:
            h, w = frames[f"image.{cams[0]}"].shape[1:3]
            out_meta["image_size"] = {"width": int(w), "height": int(h)}
        out_meta.update(self._env_meta())
        out_meta.update(self.meta)
        out_meta.update(meta or {})
        return {"meta": out_meta, "rates_hz": rates, "streams": {"wrench": wrench, "frames": frames}}
