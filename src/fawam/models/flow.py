"""Flow matching as in the paper (Method, Eq. L_stage1 and L_action / L_force).

Convention (the paper's): x_alpha = alpha * x1 + (1 - alpha) * eps with eps ~ N(0, I);
alpha = 0 is pure noise, alpha = 1 is data; the network regresses the velocity x1 - eps,
and sampling integrates dx/dalpha = v(x, alpha) from alpha = 0 to alpha = 1.
"""

import torch


def _as_batch(alpha, x):
    # alpha [B] -> [B, 1, ..., 1] so it broadcasts over any sample shape.
    return alpha.to(x.dtype).view(-1, *([1] * (x.dim() - 1)))


def sample_alpha(batch, generator=None, dist="uniform", mean=0.0, std=1.0, device=None):
    """Flow times for a batch: uniform on [0, 1], or logit-normal (sigmoid of N(mean, std^2)),
    which puts more training signal at intermediate alpha (Esser et al., 2024)."""
    if dist == "uniform":
        return torch.rand(batch, generator=generator, device=device)
    if dist == "logit_normal":
        return torch.sigmoid(mean + std * torch.randn(batch, generator=generator, device=device))
    raise ValueError(f"unknown alpha distribution {dist!r}")


def interpolate(x1, eps, alpha):
    """x_alpha = alpha * x1 + (1 - alpha) * eps  (alpha [B], x1 and eps [B, ...])."""
    a = _as_batch(alpha, x1)
    return a * x1 + (1 - a) * eps


def velocity_target(x1, eps):
    """d x_alpha / d alpha = x1 - eps, the regression target of every flow loss in the paper."""
    return x1 - eps


def flow_loss(pred_v, target, mask=None):
    """Mean squared velocity error.

    The paper writes E||v - (x1 - eps)||_2^2; we average over elements instead of summing, which
    only rescales the loss. `mask` (broadcastable to pred_v, 1 = valid) drops padded steps, e.g.
    action-chunk steps past an episode's end. With a mask each sample's error is averaged over
    its own valid elements and the samples are then averaged with equal weight: a batch mean of
    per-sample means does not depend on how a global batch is split over processes, so DDP's
    gradient average equals the single-process gradient (a pooled mean over valid elements would not).
    """
    err = (pred_v - target).pow(2)
    if mask is None:
        return err.mean()
    mask = mask.to(err.dtype)
    while mask.dim() < err.dim():
        mask = mask.unsqueeze(-1)
    mask = mask.expand_as(err)
    dims = tuple(range(1, err.dim()))
    per_sample = (err * mask).sum(dims) / mask.sum(dims).clamp_min(1.0)   # [B]
    return per_sample.mean()


def action_wrench_loss(pred_v, target, action_dim: int, mask=None, predict_wrench: bool = False,
                       lambda_force: float = 1.0) -> dict:
    """The joint objective over [actions, wrenches] (paper: L_action + lambda_F * L_force): the
    first `action_dim` channels are actions, the rest the predicted wrench (when predicted)."""
    A = action_dim
    out = {"action": flow_loss(pred_v[..., :A], target[..., :A], mask)}
    out["loss"] = out["action"]
    if predict_wrench:
        out["force"] = flow_loss(pred_v[..., A:], target[..., A:], mask)
        out["loss"] = out["action"] + lambda_force * out["force"]
    return out


@torch.no_grad()
def euler_sample(velocity_fn, shape, steps=10, generator=None, device=None, dtype=torch.float32, noise=None):
    """Integrate dx/dalpha = velocity_fn(x, alpha) from alpha = 0 (noise) to alpha = 1 (data).

    velocity_fn(x [B, ...], alpha [B]) -> [B, ...] is a closure, so a caller can keep per-chunk
    state (the action decoder keeps the video hidden states and force offsets) across steps.
    """
    x = noise if noise is not None else torch.randn(shape, generator=generator, device=device, dtype=dtype)
    dt = 1.0 / steps
    for i in range(steps):
        alpha = torch.full((x.shape[0],), i * dt, device=x.device, dtype=x.dtype)
        x = x + dt * velocity_fn(x, alpha)
    return x
