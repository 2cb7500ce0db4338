"""Held-out evaluation of a trained run (the issue's "Show" list), written to one JSON file.

    fawam train --evaluate --preset small --data data/demos --out runs/small
    python benchmarks/bench_world_model.py --run runs/small

On `max_windows` evenly spread windows of the held-out episodes (seeds disjoint from training):

World model (stage 1), in the normalised latent space the model is trained in:
  - future-latent MSE of the prediction sampled with `video_steps` Euler steps and with 1 step
    (one Euler step from noise is the model's estimate of the conditional mean E[future | memory],
    the MSE-optimal point prediction; more steps give a sharper sample, which pays for detail
    it gets wrong twice in MSE), against copying the last memory frame into every future frame;
    the margin (copy MSE - model MSE) and its ratio, overall, per future frame and per task;
  - the same in pixel space: the decoded prediction against the real future image, copying the
    last real memory image, and the autoencoder's own reconstruction of the future (its floor);
  - PNGs under <out>/eval_<run>/: per sample and view, last memory frame | true future | predicted
    future (10 steps) | predicted future (1 step), for each future frame.

Decoder (stage 2), sampled as the policy samples (video features once, `action_steps` Euler steps):
  - action MSE in physical units (absolute target poses; m^2 and rad^2 per dimension) on valid
    chunk steps, against holding the current pose (a weak bound: the expert's targets sit below
    the surface it presses), and in the normalised representation (1.0 = predicting the mean);
  - wrench MSE (N^2 for forces, (N m)^2 for torques) against holding the current wrench constant
    over the chunk.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from fawam.data.normalize import unnormalize_latents
from fawam.data.store import load_episode, provenance
from fawam.data.windows import from_representation, select_episodes, to_representation
from fawam.policies.checkpoint import read_config
from fawam.policies.fawam_policy import FawamPolicy
from fawam.train.data import LatentWindows, sample_seeds
from fawam.train.stages import encode_episode_fn, latent_cache


def _mse(a, b, axis=None):
    return np.mean((np.asarray(a, np.float64) - np.asarray(b, np.float64)) ** 2, axis=axis)


def _masked_mse(pred, true, mask):
    """pred/true [N, T, D], mask [N, T] -> per-dimension MSE over valid steps [D]."""
    m = mask[..., None].astype(np.float64)
    return ((pred - true) ** 2 * m).sum((0, 1)) / np.maximum(m.sum((0, 1)), 1.0)


def _to_uint8(x: torch.Tensor) -> np.ndarray:                          # [3, H, W] in [0, 1]
    return (x.clamp(0, 1) * 255).round().to(torch.uint8).permute(1, 2, 0).numpy()


def evaluate_run(opts, out_path=None, max_windows: int = 240, pngs: int = 4, batch: int = 16,
                 seed: int = 0, world_model: bool = True) -> dict:
    t0 = time.perf_counter()
    run_dir = Path(opts.out) / (opts.run_name or "action")
    ckpt = run_dir / "final"
    config = read_config(ckpt)
    policy = FawamPolicy.from_pretrained(ckpt)
    windows, n = policy.windows, policy.normalizer
    video, action, ae = policy.video, policy.action, policy.autoencoder
    tasks = tuple(config["data"]["tasks"])
    held = select_episodes(opts.data, "heldout", windows, tasks)
    if not held:
        raise ValueError(f"no held-out episodes in {opts.data} for tasks {tasks}")
    cache = latent_cache(opts, windows, ae)
    latents = cache.ensure([r.path for r in held], encode_episode_fn(ae))
    data = LatentWindows(held, latents, windows, n, policy.preset.video.vocab_size, anchor_stride=1)
    pick = np.unique(np.linspace(0, len(data) - 1, min(max_windows, len(data))).round().astype(int))
    video_steps = int(config.get("sampling", {}).get("video_steps", 10))
    action_steps = policy.action_steps
    seeds = sample_seeds(seed, 0, len(pick))
    images_cache: dict[int, dict] = {}

    def real_images(e):                     # windows are in episode order: keep the few latest
        if e not in images_cache:
            if len(images_cache) > 4:
                images_cache.clear()
            images_cache[e] = load_episode(held[e].path).images()
        return images_cache[e]

    png_dir = Path(opts.out) / f"eval_{opts.run_name or 'action'}"
    png_dir.mkdir(parents=True, exist_ok=True)
    png_every = max(1, len(pick) // max(pngs, 1))
    acc = {k: [] for k in ("wm_model", "wm_model1", "wm_copy", "px_model", "px_model1", "px_copy", "px_recon",
                           "task", "act_pred", "act_true", "act_hold", "mask", "w_pred", "w_true", "w_hold",
                           "act_norm_pred", "act_norm_true")}
    saved_pngs = []
    with torch.inference_mode():
        for start in range(0, len(pick), batch):
            idx = pick[start:start + batch]
            b = data.collate(idx, raw=True)
            g_seeds = seeds[start:start + batch]
            gens = [torch.Generator().manual_seed(int(s)) for s in g_seeds]
            B, V, K = b["memory"].shape[:3]
            H = windows.future_frames
            fshape = (V, H, *b["memory"].shape[3:])
            noise_v = torch.stack([torch.randn(fshape, generator=g) for g in gens])
            noise_h = torch.stack([torch.randn(fshape, generator=g) for g in gens])
            z_noise = torch.stack([torch.randn((action.config.chunk_len, action.config.z_dim), generator=g) for g in gens])
            if world_model:            # the decoder ablations share the video model: skip it
                # ---- world model
                pred = video.sample(b["memory"], b["task_id"], b["instr"], steps=video_steps, noise=noise_v)
                pred1 = video.sample(b["memory"], b["task_id"], b["instr"], steps=1, noise=noise_v)
                copy = b["memory"][:, :, -1:].expand_as(b["future"])
                acc["wm_model"].append(_mse(pred, b["future"], axis=(1, 3, 4, 5)))   # [B, H]
                acc["wm_model1"].append(_mse(pred1, b["future"], axis=(1, 3, 4, 5)))
                acc["wm_copy"].append(_mse(copy, b["future"], axis=(1, 3, 4, 5)))
                acc["task"].append(b["task_id"].numpy())
                # pixels: decode predictions, compare with the real images
                dec = lambda lat: ae.decode(unnormalize_latents(n, lat.reshape(-1, *lat.shape[3:]))).reshape(  # noqa: E731
                    *lat.shape[:3], 3, *policy.preset.image_hw)
                d_pred, d_pred1, d_true = dec(pred), dec(pred1), dec(b["future"])
                px = {k: np.zeros((B, H)) for k in ("px_model", "px_model1", "px_copy", "px_recon")}
                for i, wi in enumerate(idx):
                    e, t = data.index[int(wi)]
                    tl = data.timelines[e]
                    w = tl.window_at(int(t), windows)
                    imgs = real_images(int(e))
                    real_fut = torch.stack([torch.stack([torch.as_tensor(imgs[c][k]) for k in w["future_idx"]])
                                            for c in windows.cameras]).permute(0, 1, 4, 2, 3).float() / 255  # [V, H, 3, h, w]
                    real_last = torch.stack([torch.as_tensor(imgs[c][w["memory_idx"][-1]]) for c in windows.cameras]
                                            ).permute(0, 3, 1, 2).float() / 255                              # [V, 3, h, w]
                    for j in range(H):
                        px["px_model"][i, j] = _mse(d_pred[i, :, j], real_fut[:, j])
                        px["px_model1"][i, j] = _mse(d_pred1[i, :, j], real_fut[:, j])
                        px["px_copy"][i, j] = _mse(real_last, real_fut[:, j])
                        px["px_recon"][i, j] = _mse(d_true[i, :, j], real_fut[:, j])
                    if (start + i) % png_every == 0 and len(saved_pngs) < pngs:
                        saved_pngs.append(_save_png(png_dir, held[e], int(t), windows, real_last, real_fut,
                                                    d_pred[i], d_pred1[i]))
                for k, v in px.items():
                    acc[k].append(v)
            # ---- decoder
            hidden = video.hidden_states(b["memory"], b["task_id"], b["instr"], future_noisy=noise_h,
                                         alpha=torch.zeros(B))
            a_norm, w_norm = action.sample(hidden, b["proprio"], b["wrench_window"], steps=action_steps, noise=z_noise)
            raw = b["raw"]
            pose = raw["proprio"][:, :6]
            acc["act_pred"].append(from_representation(n.unnormalize("action", a_norm.double().numpy()), pose,
                                                       windows.action_repr))
            acc["act_true"].append(raw["actions_abs"])
            acc["act_norm_pred"].append(a_norm.double().numpy())
            acc["act_norm_true"].append(n.normalize("action", to_representation(raw["actions_abs"], pose,
                                                                                 windows.action_repr)))
            acc["act_hold"].append(np.repeat(pose[:, None], windows.chunk_len, axis=1))
            acc["mask"].append(raw["mask"])
            acc["w_true"].append(raw["future_wrench"])
            acc["w_hold"].append(np.repeat(raw["current_wrench"][:, None], windows.chunk_len, axis=1))
            if w_norm is not None:
                acc["w_pred"].append(n.unnormalize("wrench", w_norm.double().numpy()))
    cat = {k: np.concatenate(v) for k, v in acc.items() if v}
    report = _report(cat, windows, tasks, video_steps, action_steps, world_model)
    report.update({
        "run": str(run_dir), "checkpoint": str(ckpt), "command": " ".join(sys.argv),
        "provenance": provenance(), "eval_seed": seed, "windows_evaluated": int(len(pick)),
        "heldout_episodes": len(held),
        "heldout_seeds": {t: sorted(r.seed for r in held if r.task == t) for t in tasks},
        "train_seeds": config["data"].get("train_seeds"), "pngs": saved_pngs,
        "eval_seconds": round(time.perf_counter() - t0, 1), "config": config,
    })
    out_path = Path(out_path) if out_path else Path(opts.out) / f"eval_{opts.run_name or 'action'}.json"
    out_path.write_text(json.dumps(report, indent=1))
    report["summary"]["json"] = str(out_path)
    return report


def _save_png(png_dir, ref, t, windows, real_last, real_fut, d_pred, d_pred1) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = []
    for v, cam in enumerate(windows.cameras):
        tiles = [_to_uint8(real_last[v])]
        for j in range(real_fut.shape[1]):
            tiles += [_to_uint8(real_fut[v, j]), _to_uint8(d_pred[v, j]), _to_uint8(d_pred1[v, j])]
        rows.append(np.concatenate([np.pad(x, ((2, 2), (2, 2), (0, 0)), constant_values=255) for x in tiles], axis=1))
    grid = np.concatenate(rows, axis=0)
    path = png_dir / f"{ref.task}_seed{ref.seed}_t{t:04d}.png"
    plt.imsave(path, grid)
    return str(path)


def _ratio(model, copy):
    return {"model_mse": float(model), "copy_last_mse": float(copy), "margin": float(copy - model),
            "relative_improvement": float(1 - model / copy) if copy > 0 else None}


def _report(c, windows, tasks, video_steps, action_steps, world_model=True) -> dict:
    wm = {} if not world_model else {f"latent_{video_steps}_steps": _ratio(c["wm_model"].mean(), c["wm_copy"].mean()),
          "latent_1_step": _ratio(c["wm_model1"].mean(), c["wm_copy"].mean()),
          "latent_per_future_frame": [
              {"frame_offset": int((j + 1) * windows.future_stride),
               f"{video_steps}_steps": _ratio(c["wm_model"][:, j].mean(), c["wm_copy"][:, j].mean()),
               "1_step": _ratio(c["wm_model1"][:, j].mean(), c["wm_copy"][:, j].mean())}
              for j in range(c["wm_model"].shape[1])],
          "latent_per_task": {
              t: _ratio(c["wm_model1"][c["task"] == i].mean(), c["wm_copy"][c["task"] == i].mean())
              for i, t in enumerate(windows.tasks) if t in tasks and np.any(c["task"] == i)},
          f"pixel_{video_steps}_steps": _ratio(c["px_model"].mean(), c["px_copy"].mean()),
          "pixel_1_step": _ratio(c["px_model1"].mean(), c["px_copy"].mean()),
          "pixel_autoencoder_reconstruction_mse": float(c["px_recon"].mean()),
          "note": "latent MSE in the normalised latent space (per-channel standardised); pixel MSE on [0, 1] RGB"}
    mask = c["mask"]
    a_pred, a_hold = _masked_mse(c["act_pred"], c["act_true"], mask), _masked_mse(c["act_hold"], c["act_true"], mask)
    dec = {"action_steps": action_steps,
           "action_mse_per_dim": a_pred.tolist(), "action_mse_pos_m2": float(a_pred[:3].mean()),
           "action_mse_rot_rad2": float(a_pred[3:].mean()),
           "hold_pose_mse_per_dim": a_hold.tolist(), "hold_pose_mse_pos_m2": float(a_hold[:3].mean()),
           "hold_pose_mse_rot_rad2": float(a_hold[3:].mean()),
           "action_mse_normalised": float(_masked_mse(c["act_norm_pred"], c["act_norm_true"], mask).mean()),
           "action_rmse_pos_mm": float(1000 * np.sqrt(a_pred[:3].mean())),
           "hold_pose_rmse_pos_mm": float(1000 * np.sqrt(a_hold[:3].mean()))}
    w_hold = _masked_mse(c["w_hold"], c["w_true"], mask)
    dec["hold_wrench_mse_per_dim"] = w_hold.tolist()
    dec["hold_wrench_mse_force_n2"] = float(w_hold[:3].mean())
    dec["hold_wrench_mse_torque_nm2"] = float(w_hold[3:].mean())
    if "w_pred" in c:
        w_pred = _masked_mse(c["w_pred"], c["w_true"], mask)
        dec.update({"wrench_mse_per_dim": w_pred.tolist(), "wrench_mse_force_n2": float(w_pred[:3].mean()),
                    "wrench_mse_torque_nm2": float(w_pred[3:].mean()),
                    "wrench_force_beats_hold": bool(w_pred[:3].mean() < w_hold[:3].mean()),
                    "wrench_force_relative_improvement": float(1 - w_pred[:3].mean() / w_hold[:3].mean())})
    summary = {} if not world_model else {
        "world_model_latent_mse_1_step": wm["latent_1_step"]["model_mse"],
        f"world_model_latent_mse_{video_steps}_steps": wm[f"latent_{video_steps}_steps"]["model_mse"],
        "copy_last_latent_mse": wm["latent_1_step"]["copy_last_mse"],
        "world_model_margin_1_step": wm["latent_1_step"]["margin"],
        f"world_model_margin_{video_steps}_steps": wm[f"latent_{video_steps}_steps"]["margin"]}
    summary.update({
        "action_rmse_pos_mm": dec["action_rmse_pos_mm"], "hold_pose_rmse_pos_mm": dec["hold_pose_rmse_pos_mm"],
        "action_mse_rot_rad2": dec["action_mse_rot_rad2"], "action_mse_normalised": dec["action_mse_normalised"],
        "wrench_mse_force_n2": dec.get("wrench_mse_force_n2"), "hold_wrench_mse_force_n2": dec["hold_wrench_mse_force_n2"],
        "wrench_mse_torque_nm2": dec.get("wrench_mse_torque_nm2"),
        "hold_wrench_mse_torque_nm2": dec["hold_wrench_mse_torque_nm2"],
    })
    return {"world_model": wm, "decoder": dec, "summary": summary}
