"""Closed-loop evaluation (SPEC 7; paper Sec. 4): success rates of a policy (+ corrector) through
the runtime loop, the number every claim of the paper is. Sits above runtime, sim and policies,
beside collect; only the CLI imports it.

    config.py    EvalCommand (`fawam eval`'s options), the episode config that defines a result
    rollout.py   one episode through fawam.runtime.ControlLoop, measured from the robot's truth
    run.py       the trials: evaluation seeds, parallel workers, resume, eval_info.json
    stats.py     success rates with 95% Wilson intervals, the success table
    video.py     a rollout's video: views, measured vs predicted wrench, the gate and tau

Importing this package does not import torch or MuJoCo (the CLI's --help stays fast).
"""
