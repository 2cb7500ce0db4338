"""The Franka robot under the runtime against franky-sim on 127.0.0.1 (no hardware): tracking of a
scripted square (mm), command-to-state latency (a step's onset and the square's best-fit lag, ms)
and the 120 Hz loop period and jitter (p50 / p99, ms), for the default impedance and a stiffer one.

    python benchmarks/bench_franka_loopback.py [--out outputs/bench_franka_loopback.json]

Needs the `franka` extra. Numbers are for the simulated FR3 (franky-sim's MuJoCo model and its
joint friction) on this machine's scheduler without a realtime kernel: no real-robot claim.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from fawam.robots.franka.config import FrankaConfig
from fawam.robots.franka.loopback import LoopbackSim
from fawam.robots.franka.robot import FrankaRobot
from fawam.robots.franka.square import SquarePolicy, square_metrics
from fawam.runtime import ControlLoop, RuntimeConfig
from fawam.sim.robot import ImpedanceGains

GAINS = {"default_600": ImpedanceGains(),
         "stiff_2000": ImpedanceGains(kp_trans_n_per_m=2000.0, kv_trans_ns_per_m=90.0, kp_rot_nm_per_rad=60.0,
                                      kv_rot_nms_per_rad=2.4)}


def step_onset_ms(robot: FrankaRobot, step_m: float = 0.01, moved_m: float = 0.0005, trials: int = 5) -> list[float]:
    """From the command of a `step_m` x step to the first sample that moved `moved_m` along it."""
    out = []
    for i in range(trials):
        for _ in range(60):                                     # settle
            robot.command(robot._target)
            robot.advance()
        start = robot.read_wrench().proprio[:6].copy()
        target = start.copy()
        target[0] += step_m * (1 if i % 2 == 0 else -1)
        t_cmd = time.monotonic()
        robot.command(target)
        for _ in range(120):
            robot.advance()
            p = robot.read_wrench().proprio
            if abs(p[0] - start[0]) >= moved_m:
                out.append(1e3 * (time.monotonic() - t_cmd))
                break
    return out


def run(gains: ImpedanceGains) -> dict:
    with LoopbackSim(max_s=120) as sim:
        robot = FrankaRobot(FrankaConfig(host=sim.host, realtime="ignore", gains=gains))
        try:
            robot.reset()
            policy = SquarePolicy(side_m=0.04, speed_m_s=0.04, dwell_s=0.5)
            n0 = len(robot.tick_wall_s)
            with ControlLoop(robot, policy, config=RuntimeConfig(record_trace=True)) as loop:
                out = loop.run(duration_s=policy.duration_s)
            m = square_metrics(out.trace, policy, list(robot.tick_wall_s)[n0 + 1:])
            m["step_onset_ms"] = step_onset_ms(robot)
            m["error"], m["fault"] = out.summary["error"], out.summary["status"]["fault"]
        finally:
            robot.close()
    return m


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="outputs/bench_franka_loopback.json")
    a = p.parse_args()
    res = {}
    for name, g in GAINS.items():
        res[name] = m = run(g)
        on = np.array(m["step_onset_ms"])
        print(f"{name}: path error rms {m['path_error_mm']['rms']:.1f} / max {m['path_error_mm']['max']:.1f} mm, "
              f"corners {[round(c, 1) for c in m['corner_error_mm']]} mm, lag {m['lag_ms']:.0f} ms, "
              f"step onset median {np.median(on):.1f} ms (of {len(on)}), "
              f"period p50 {m['period_ms']['p50']:.3f} / p99 {m['period_ms']['p99']:.3f} ms, "
              f"jitter p50 {m['period_jitter_ms']['p50']:.3f} / p99 {m['period_jitter_ms']['p99']:.3f} ms")
        time.sleep(1.0)                                          # the next simulator's port
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(res, indent=2))
    print(a.out)


if __name__ == "__main__":
    main()
