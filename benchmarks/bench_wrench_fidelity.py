"""Wrench fidelity: what the tared, filtered wrist reading says against MuJoCo's true contact force.

Targets (issue 2): pressing a surface with a commanded 10 N, the reading is within 0.5 N of the
true contact normal force; sliding at 5 cm/s its standard deviation is <= 1 N (suite v0: the ideal
impedance presses steadily). On suite v1 the FR3's joint friction makes the force itself
stick-slip while sliding, so the sensor is judged by how closely the reading follows the true
force (rms of reading - truth while sliding), and the force's own spread is reported beside it.

    python benchmarks/bench_wrench_fidelity.py --trials 10 [--suite-version v0]
"""

from __future__ import annotations

import argparse
import statistics

import numpy as np

from fawam.sim.tasks.erase_whiteboard import BOARD_CENTER, TOOL_LEN_M, EraseWhiteboardEnv


def trial(seed: int, inclination_rad: float, suite_version: str) -> tuple[float, float, float, float]:
    env = EraseWhiteboardEnv(render=False, suite_version=suite_version)
    env.reset(seed=seed, options={"variation": {"inclination_rad": inclination_rad, "height_m": 0.0}})
    R = np.array([[np.cos(inclination_rad), 0, np.sin(inclination_rad)], [0, 1, 0],
                  [-np.sin(inclination_rad), 0, np.cos(inclination_rad)]])
    n, t = R[:, 2], R[:, 0]
    depth = 10.0 / env.config.gains.kp_trans_n_per_m  # commanded 10 N through the impedance
    x0 = -0.06
    start = env.tool_pose()

    def target(x):
        # y = 0.1 m keeps the eraser off the ink, so nothing ends the episode
        p = BOARD_CENTER + R @ np.array([x, 0.1, 0.0]) + n * (TOOL_LEN_M - depth)
        return np.array([*p, 0.0, inclination_rad, 0.0])

    for k in range(60):  # approach
        info = env.step(start + (target(x0) - start) * min(1.0, k / 40))[4]
        assert info["failure_reason"] is None, (k, info["failure_reason"], info["contact_force_n"])
    reading, truth = [], []
    for _ in range(45):  # hold 1.5 s
        info = env.step(target(x0))[4]
        reading += list(info["wrench_filtered"][:, 2])
        truth += list(info["contact_force_n"])
    press_err = float(np.mean(reading[-60:]) - np.mean(truth[-60:]))
    slide, slide_truth = [], []
    for k in range(75):  # slide 2.5 s at 5 cm/s, drop the first 0.5 s
        info = env.step(target(x0 + 0.05 * k / 30))[4]
        if k >= 15:
            slide += list(info["wrench_filtered"][:, 2])
            slide_truth += list(info["contact_force_n"])
    # the filter lags the truth by its group delay: compare with the truth low-passed the same way
    from fawam.signal import WrenchFilter

    f = WrenchFilter(cutoff_hz=env.config.filter_cutoff_hz, fs_hz=120.0)
    f(np.array([0, 0, slide_truth[0], 0, 0, 0]))
    for _ in range(240):   # settle the filter at the first value
        f(np.array([0, 0, slide_truth[0], 0, 0, 0]))
    truth_lp = np.array([f(np.array([0, 0, v, 0, 0, 0]))[2] for v in slide_truth])
    track_rms = float(np.sqrt(np.mean((np.array(slide) - truth_lp) ** 2)))
    return press_err, float(np.std(slide)), float(np.mean(truth[-60:])), track_rms


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--trials", type=int, default=10)
    p.add_argument("--suite-version", default="v1", choices=("v1", "v0"))
    args = p.parse_args()
    rng = np.random.default_rng(0)
    rows = [trial(s, float(rng.uniform(-0.25, 0.25)), args.suite_version) for s in range(args.trials)]
    errs, stds, truths, tracks = zip(*rows)
    worst_err = max(abs(e) for e in errs)
    print(f"press 10 N: true normal force median {statistics.median(truths):.2f} N; "
          f"|reading - truth| median {statistics.median(map(abs, errs)):.3f} N, worst {worst_err:.3f} N "
          f"(target <= 0.5) {'ok' if worst_err <= 0.5 else 'MISS'}")
    print(f"slide 5 cm/s: reading std median {statistics.median(stds):.3f} N, worst {max(stds):.3f} N "
          f"(v0 target <= 1.0) {'ok' if max(stds) <= 1.0 else 'MISS'}")
    print(f"slide 5 cm/s: rms(reading - truth low-passed alike) median {statistics.median(tracks):.3f} N, "
          f"worst {max(tracks):.3f} N (target <= 0.5) {'ok' if max(tracks) <= 0.5 else 'MISS'}")


if __name__ == "__main__":
    main()
