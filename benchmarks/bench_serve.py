"""Load on the policy server: N concurrent clients (default 8) for S seconds (default 60), each as
fast as its replies come (or at --rate-hz, the clients spread over the period), over loopback. Checks that no response is dropped or
mixed up, and reports the round trip beside in-process inference of the same policy.

    python benchmarks/bench_serve.py                                   # tiny untrained policy, 8 x 60 s
    python benchmarks/bench_serve.py --checkpoint runs/small/action/final --seconds 10 --rate-hz 1

The server (fawam.serving.PolicyServer, one FawamPolicy.fork() per connection) runs in this
process; the clients are threads of one spawned process that imports no torch. Every request
carries a request id (client-n) and an observation drawn from the seed (client, n); a reply is
"mixed up" if its id is not its request's, "dropped" if it never comes (timeout, closed
connection) or is an error. After the run, the first --verify clients' whole sequences are
replayed in process (their own fork, the same reset seed, the same observations) and every
reply must equal the replayed chunk bit for bit: each reply is its own request's chunk.
"""

import argparse
import hashlib
import json
import os
import statistics
import sys
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "src"))


def observation(client: int, n: int, spec: dict) -> dict:
    rng = np.random.default_rng([client, n])
    W, H = spec["image_size"]
    return {"images": {c: rng.integers(0, 256, (H, W, 3), dtype=np.uint8) for c in spec["cameras"]},
            "wrench": rng.normal(size=(spec["wrench_window"], 6)).astype(np.float32),
            "proprio": rng.normal(size=12).astype(np.float32), "instruction": spec["instruction"]}


def digest(actions, wrenches) -> str:
    h = hashlib.sha256(np.ascontiguousarray(actions, dtype=np.float64).tobytes())
    if wrenches is not None:
        h.update(np.ascontiguousarray(wrenches, dtype=np.float64).tobytes())
    return h.hexdigest()[:16]


def _client(url: str, client: int, clients: int, seconds: float, rate_hz: float, spec: dict, out: dict) -> None:
    from websockets.sync.client import connect

    from fawam.runtime.protocol import packb, unpackb

    rec = out[client] = {"sent": 0, "replied": 0, "mixed": 0, "errors": 0, "dropped": 0, "rtt_s": [], "infer_ms": [],
                         "digests": []}
    with connect(url, max_size=None, compression=None, open_timeout=10) as ws:
        unpackb(ws.recv(timeout=10))
        ws.send(packb({"reset": True, "seed": client, "request_id": f"{client}-reset"}))
        assert unpackb(ws.recv(timeout=30))["request_id"] == f"{client}-reset"
        t_end, n = time.monotonic() + seconds, 0
        if rate_hz > 0:                        # a fleet is not synchronised: clients spread over the period
            time.sleep(client / (clients * rate_hz))
        while time.monotonic() < t_end:
            t_start = time.perf_counter()
            rid = f"{client}-{n}"
            obs = observation(client, n, spec)
            t0 = time.perf_counter()           # the round trip: packing, both ways on the wire, unpacking
            rec["sent"] += 1
            try:
                ws.send(packb({**obs, "request_id": rid}))
                reply = unpackb(ws.recv(timeout=30))
            except Exception:  # noqa: BLE001 - counted, the connection is gone
                rec["dropped"] += 1
                break
            rec["rtt_s"].append(time.perf_counter() - t0)
            if reply.get("request_id") != rid:
                rec["mixed"] += 1
            elif "error" in reply:
                rec["errors"] += 1
            else:
                rec["replied"] += 1
                rec["infer_ms"].append(reply["server_timing"]["infer_ms"])
                rec["digests"].append(digest(reply["actions"], reply["wrenches"]))
            n += 1
            if rate_hz > 0:
                time.sleep(max(0.0, 1.0 / rate_hz - (time.perf_counter() - t_start)))


def run_clients(url: str, clients: int, seconds: float, rate_hz: float, spec: dict) -> dict:
    """In a spawned process: `clients` threads, each with its own connection; their records."""
    out: dict = {}
    threads = [threading.Thread(target=_client, args=(url, c, clients, seconds, rate_hz, spec, out)) for c in range(clients)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return {"records": out, "torch_imported": "torch" in sys.modules}


def pct(values, q) -> float | None:
    return round(float(np.percentile(values, q)), 2) if len(values) else None


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--checkpoint", help="an action-stage checkpoint (default: untrained weights of --preset)")
    ap.add_argument("--preset", default="tiny")
    ap.add_argument("--clients", type=int, default=8)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--rate-hz", type=float, default=0.0, help="requests per second per client (0: as fast as replies)")
    ap.add_argument("--workers", type=int, default=1, help="server inference threads")
    ap.add_argument("--threads", type=int, default=1, help="torch threads")
    ap.add_argument("--verify", type=int, default=2, help="clients whose every reply is replayed in process")
    ap.add_argument("--out", help="write the result JSON here")
    args = ap.parse_args()
    import torch

    from bench_policy import untrained_policy
    from fawam.policies.fawam_policy import FawamPolicy
    from fawam.serving.server import ObservationSpec, PolicyServer

    torch.set_num_threads(args.threads)
    base = FawamPolicy.from_pretrained(args.checkpoint) if args.checkpoint else untrained_policy(args.preset)
    H, W = base.preset.image_hw
    spec = {"image_size": [W, H], "cameras": list(base.windows.cameras), "wrench_window": base.windows.wrench_window,
            "instruction": next(iter(base.instructions.values()))}
    obs_spec = ObservationSpec(tuple(base.windows.cameras), (H, W), base.windows.wrench_window)
    server = PolicyServer(base.fork, {"policy": args.checkpoint or f"untrained:{args.preset}"}, obs_spec, port=0,
                          workers=args.workers).start()
    try:
        with ProcessPoolExecutor(1, mp_context=get_context("spawn")) as pool:
            t0 = time.perf_counter()
            res = pool.submit(run_clients, server.url, args.clients, args.seconds, args.rate_hz, spec).result()
            wall_s = time.perf_counter() - t0
    finally:
        server.stop()
    recs = res["records"]
    verified, inproc_s = {}, []
    for c in range(min(args.verify, args.clients)):       # replay: the same fork, seed and observations
        p = base.fork()
        p.reset(seed=c)
        got = recs[c]["digests"]
        ok = True
        for n, d in enumerate(got):
            t = time.perf_counter()
            a, w = p.predict_chunk(observation(c, n, spec))
            inproc_s.append(time.perf_counter() - t)
            ok &= digest(a, w) == d
        verified[c] = {"replies": len(got), "all_equal": bool(ok)}
    rtt = [1e3 * x for r in recs.values() for x in r["rtt_s"]]
    infer = [x for r in recs.values() for x in r["infer_ms"]]
    inproc = [1e3 * x for x in inproc_s]
    total = {k: sum(r[k] for r in recs.values()) for k in ("sent", "replied", "mixed", "errors", "dropped")}
    out = {"clients": args.clients, "seconds": args.seconds, "rate_hz": args.rate_hz, "workers": args.workers,
           "torch_threads": args.threads, "policy": args.checkpoint or f"untrained:{args.preset}",
           "image_hw": [H, W], "wall_s": round(wall_s, 1), **total,
           "per_client_replied": [recs[c]["replied"] for c in range(args.clients)],
           "throughput_rps": round(total["replied"] / args.seconds, 1),
           "round_trip_ms": {"p50": pct(rtt, 50), "p99": pct(rtt, 99), "max": pct(rtt, 100)},
           "server_infer_ms": {"p50": pct(infer, 50), "p99": pct(infer, 99)},
           "in_process_infer_ms": {"p50": pct(inproc, 50), "p99": pct(inproc, 99), "n": len(inproc)},
           "verified_clients": verified, "client_process_imported_torch": res["torch_imported"],
           "load_avg_1min": round(os.getloadavg()[0], 2), "cpus": os.cpu_count()}
    out["ok"] = (total["mixed"] == total["dropped"] == total["errors"] == 0 and total["replied"] == total["sent"]
                 and all(v["all_equal"] for v in verified.values()))
    print(json.dumps(out, indent=1))
    if args.out:
        with open(args.out, "w") as f:
            json.dump(out, f, indent=1)
    return 0 if out["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
