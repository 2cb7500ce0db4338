"""Latency of one chunk prediction and training throughput per stage, on CPU by default.

One chunk = the video DiT's hidden states once (memory frames + noise future, alpha = 0) and
`--steps` Euler steps of the action decoder reusing them (SPEC 5). The `small` preset's budget is
a median of <= 100 ms at batch 1 on 1-2 threads.

    python benchmarks/bench_models.py --preset small --threads 1
"""

import argparse
import statistics
import time

import torch

from fawam.models import ActionDiT, ConvAutoencoder, VideoDiT
from fawam.presets import model_preset


def timings(fn, iters, warmup=3):
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(iters):
        t = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t)
    return out


def ms(ts):
    ts = sorted(ts)
    return f"median {1e3 * statistics.median(ts):7.1f} ms   p90 {1e3 * ts[int(0.9 * (len(ts) - 1))]:7.1f} ms"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--preset", default="small")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--iters", type=int, default=50)
    ap.add_argument("--steps", type=int, default=10, help="Euler steps of the action decoder")
    ap.add_argument("--train-iters", type=int, default=5)
    ap.add_argument("--bf16", action="store_true", help="also time chunk prediction under bf16 autocast")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)

    p = model_preset(args.preset)
    ae, video, action = ConvAutoencoder(p.autoencoder), VideoDiT(p.video), ActionDiT(p.action)
    count = lambda m: sum(x.numel() for x in m.parameters()) / 1e6  # noqa: E731
    print(f"preset {args.preset}  threads {torch.get_num_threads()}  torch {torch.__version__}")
    print(f"params (M): autoencoder {count(ae):.2f}  video {count(video):.2f}  action {count(action):.2f}")

    v, a = p.video, p.action

    def batch(B):
        return dict(
            memory=torch.randn(B, v.num_views, v.memory_frames, v.latent_channels, *v.latent_hw),
            future=torch.randn(B, v.num_views, v.future_frames, v.latent_channels, *v.latent_hw),
            task_id=torch.zeros(B, dtype=torch.long), instr=torch.randint(1, v.vocab_size, (B, 8)),
            proprio=torch.randn(B, a.proprio_dim), wrench_window=torch.randn(B, a.force.window, 6),
            actions=torch.randn(B, a.chunk_len, a.action_dim), future_wrench=torch.randn(B, a.chunk_len, 6),
            images=torch.randint(0, 256, (B, 3, *p.image_hw), dtype=torch.uint8))

    # ------------------------------------------------------------------ chunk latency, batch 1
    b = batch(1)
    video.eval(), action.eval()

    def features():
        return video.hidden_states(b["memory"], b["task_id"], b["instr"])

    def chunk():
        return action.sample(features(), b["proprio"], b["wrench_window"], steps=args.steps)

    with torch.inference_mode():
        hidden = features()
        print(f"chunk (video once + {args.steps} action steps), batch 1, fp32: {ms(timings(chunk, args.iters))}")
        print(f"  video hidden states only:                    {ms(timings(features, args.iters))}")
        sample = lambda: action.sample(hidden, b["proprio"], b["wrench_window"], steps=args.steps)  # noqa: E731
        print(f"  action decoder sampling only:                {ms(timings(sample, args.iters))}")
        if args.bf16:
            with torch.autocast("cpu", dtype=torch.bfloat16):
                print(f"chunk, batch 1, bf16 autocast:                 {ms(timings(chunk, args.iters))}")

    # ------------------------------------------------------------------ training throughput
    def throughput(name, model, loss_fn, B):
        model.train()
        opt = torch.optim.AdamW(model.parameters(), lr=1e-4)

        def step():
            loss = loss_fn()
            opt.zero_grad()
            loss.backward()
            opt.step()

        ts = timings(step, args.train_iters, warmup=1)
        print(f"{name:46s} batch {B:3d}: {B / statistics.median(ts):8.1f} samples/s")

    B = 8
    b = batch(B)
    throughput("stage 0 autoencoder fwd+bwd", ae, lambda: ae.loss(b["images"]), B)
    B = 4
    b = batch(B)
    throughput("stage 1 video DiT fwd+bwd", video,
               lambda: video.loss(b["memory"], b["future"], b["task_id"], b["instr"]), B)
    B = 16
    b = batch(B)
    video.eval()
    with torch.no_grad():
        cached = video.hidden_states(b["memory"], b["task_id"], b["instr"])
    args_ = lambda h: (b["actions"], h, b["proprio"], b["wrench_window"], b["future_wrench"])  # noqa: E731
    throughput("stage 2 action decoder fwd+bwd (cached video)", action, lambda: action.loss(*args_(cached))["loss"], B)

    def with_video():
        with torch.no_grad():                                           # the video model is frozen
            h = video.hidden_states(b["memory"], b["task_id"], b["instr"])
        return action.loss(*args_(h))["loss"]

    throughput("stage 2 incl. frozen video forward", action, with_video, B)


if __name__ == "__main__":
    main()
