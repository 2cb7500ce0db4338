"""Runtime overhead: what the loop itself costs per 120 Hz tick, without the robot's own time.

A trivial policy (a constant pose) and the null corrector, so what is measured is the loop:
scheduling, the chunk worker hand-off, the wrench window, the corrector call plumbing, the
safety layer and the event log. Two robots:

  null   a pure-Python robot whose calls cost ~nothing: every microsecond is the runtime's
  sim    Erase Whiteboard (SimRobot), without and with the three cameras at 30 Hz; the time spent
         inside robot calls (physics, rendering) is subtracted tick by tick

Reported: runtime overhead per tick, median / p99 in microseconds, twice: by the wall clock
(what a tick takes, including any time the OS gave the core to another process) and by the
main thread's CPU clock (what the runtime computes, immune to preemption on a loaded machine);
and simulated seconds per wall second of the whole rollout. The budget is the 8.3 ms wrench
period; the overhead should be a small fraction of it. Run on an otherwise idle machine for
meaningful wall-clock p99s (the load average is printed).

    python benchmarks/bench_runtime.py --seconds 20
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from fawam.runtime import ConstantPolicy, ControlLoop, NullCorrector, RuntimeConfig, WrenchSample
from fawam.sim import make_env
from fawam.sim.robot_io import SimRobot


class NullRobot:
    """Free physics: time advances by a tick per advance(), the sample never changes but its time."""

    realtime = False
    wrench_hz = 120.0
    workspace_lo = -np.ones(6)
    workspace_hi = np.ones(6)

    def reset(self, seed=None, options=None):
        self.k = 0
        self.pose = np.zeros(12)
        return {}

    def time_s(self):
        return self.k / self.wrench_hz

    def read_wrench(self):
        return WrenchSample(self.k / self.wrench_hz, np.zeros(6), np.zeros(6), self.pose)

    def observe(self):
        return {"proprio": self.pose.astype(np.float32), "instruction": "benchmark"}

    def command(self, target):
        pass

    def advance(self):
        self.k += 1

    def status(self):
        return {"done": False, "success": False, "failure_reason": None}

    def close(self):
        pass


class Timed:
    """Wraps a robot; per tick: wall and thread-CPU time between consecutive advance() ends, and
    the part of each spent inside robot calls."""

    def __init__(self, inner):
        self.inner = inner
        self.realtime, self.wrench_hz = inner.realtime, inner.wrench_hz
        self.workspace_lo, self.workspace_hi = inner.workspace_lo, inner.workspace_hi

    def _timed(self, name, *args, **kw):
        t0, c0 = time.perf_counter(), time.thread_time()
        out = getattr(self.inner, name)(*args, **kw)
        self._in_robot += time.perf_counter() - t0
        self._in_robot_cpu += time.thread_time() - c0
        return out

    def reset(self, seed=None, options=None):
        out = self.inner.reset(seed=seed, options=options)
        self.tick_wall, self.tick_robot, self.tick_cpu, self.tick_robot_cpu = [], [], [], []
        self._in_robot, self._in_robot_cpu, self._t_last, self._c_last = 0.0, 0.0, None, None
        return out

    def time_s(self):
        return self._timed("time_s")

    def read_wrench(self):
        return self._timed("read_wrench")

    def observe(self):
        return self._timed("observe")

    def command(self, target):
        return self._timed("command", target)

    def status(self):
        return self._timed("status")

    def advance(self):
        self._timed("advance")
        now, cpu = time.perf_counter(), time.thread_time()
        if self._t_last is not None:
            self.tick_wall.append(now - self._t_last)
            self.tick_robot.append(self._in_robot)
            self.tick_cpu.append(cpu - self._c_last)
            self.tick_robot_cpu.append(self._in_robot_cpu)
        self._t_last, self._c_last, self._in_robot, self._in_robot_cpu = now, cpu, 0.0, 0.0

    def close(self):
        self.inner.close()


def measure(robot, pose, corrector_hz: float, seconds: float) -> dict:
    timed = Timed(robot)
    with ControlLoop(timed, ConstantPolicy(pose), NullCorrector(), RuntimeConfig(corrector_hz=corrector_hz)) as loop:
        t0 = time.perf_counter()
        r = loop.run(seed=0, duration_s=seconds)
        wall = time.perf_counter() - t0
    wall_us = (np.array(timed.tick_wall) - np.array(timed.tick_robot)) * 1e6
    cpu_us = (np.array(timed.tick_cpu) - np.array(timed.tick_robot_cpu)) * 1e6
    return {"median_us": float(np.median(wall_us)), "p99_us": float(np.percentile(wall_us, 99)),
            "cpu_median_us": float(np.median(cpu_us)), "cpu_p99_us": float(np.percentile(cpu_us, 99)),
            "sim_per_wall": r.summary["sim_time_s"] / wall, "ticks": r.summary["ticks"]}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per measurement")
    args = p.parse_args()
    rows = []
    for hz in (10.0, 120.0):
        rows.append(("null robot", hz, measure(NullRobot(), np.zeros(6), hz, args.seconds)))
    for render in (False, True):
        env = make_env("erase_whiteboard", render=render, time_limit_s=max(60.0, args.seconds + 1))
        for hz in (10.0, 120.0):
            rows.append((f"sim {'3 cameras' if render else 'no render'}", hz,
                         measure(SimRobot(env), env.home_pose, hz, args.seconds)))
        env.close()
    print(f"loop overhead per 120 Hz tick (trivial policy, null corrector), {args.seconds:g} s simulated each; "
          f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    print(f"{'robot':18s} {'corrector':>9s} {'wall median':>12s} {'wall p99':>9s} {'cpu median':>11s} {'cpu p99':>8s} "
          f"{'sim s / wall s':>15s}")
    for name, hz, m in rows:
        print(f"{name:18s} {hz:7.0f}Hz {m['median_us']:10.1f}us {m['p99_us']:7.0f}us {m['cpu_median_us']:9.1f}us "
              f"{m['cpu_p99_us']:6.0f}us {m['sim_per_wall']:14.1f}x")
    for key, what in (("p99_us", "wall"), ("cpu_p99_us", "cpu")):
        worst = max(m[key] for _, _, m in rows)
        print(f"worst {what} p99 {worst:.0f} us = {worst / (1e6 / 120) * 100:.1f}% of the 8333 us wrench period")


if __name__ == "__main__":
    main()
