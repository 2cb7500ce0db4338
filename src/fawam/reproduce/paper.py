"""The paper's numbers, once, each cited to the table or figure it is read from (the seed paper's
text; SPEC 8 repeats Table 1's averages). Tasks are in the paper's column order, which is
fawam.suite.TASK_NAMES: Erase Board, Peel Cucumber, Pivot Box, Wipe Vase. All on the real robot.
"""

from __future__ import annotations

PAPER_TRIALS = 20            # "20 evaluation trials per task" (Experiments)
PAPER_PERTURB_TRIALS = 5     # "five real-world trials" per perturbation setting (Sec. Robustness)

# Table 1, "Real-world evaluation results": successes out of 20 per task, and Avg. SR (%).
TABLE1 = {
    "pi05": ((9, 8, 10, 11), 47.50),
    "ge_act": ((9, 10, 9, 11), 48.75),
    "forcevla": ((11, 14, 13, 13), 63.75),
    "tavla": ((10, 17, 14, 10), 63.75),
    "fawam_base": ((14, 15, 16, 14), 73.75),
    "fawam": ((15, 19, 17, 17), 85.00),
}

# Table 2, "Ablation study" (Obs / Pre / Res): the rows by the run that stands for them here.
TABLE2 = {
    "ge_act": ((9, 10, 9, 11), 48.75),          # no force part (the GE-Act row of Table 1)
    "obs_only": ((12, 12, 9, 12), 56.25),       # Obs
    "fawam_base": ((14, 15, 16, 14), 73.75),    # Obs + Pre
    "res_only": ((12, 15, 12, 15), 67.50),      # Res
    "fawam": ((15, 19, 17, 17), 85.00),         # Obs + Pre + Res
}

# Table 3, "Results under perturbations": successes out of 5. Its third column is headed "Slice
# cucumber" in the table but the text describes "moving the sand-filled box during pivoting":
# it is read as Pivot Box.
TABLE3 = {
    "fawam_base_perturb": (0, 2, 0, 1),         # w/o correction model
    "fawam_perturb": (3, 5, 4, 4),              # w/ correction model
}

# Figure "Execution time comparison" (mean time to complete, s). Its legend says Base, Obs,
# Obs+Obj, Res, Full; "Obs+Obj" is read as Obs+Pre (the figure complements Table 2).
EXECUTION_TIME_S = {
    "ge_act": (47.9, 37.9, 38.7, 42.6),
    "obs_only": (35.2, 59.0, 40.0, 38.5),
    "fawam_base": (38.2, 45.4, 42.6, 37.2),
    "res_only": (39.6, 56.3, 37.8, 34.7),
    "fawam": (29.3, 36.3, 23.2, 31.8),
}

# Appendix, "Residual Activation Threshold": the figure's values are not in the text, only its
# reading, which is what the claims table compares against.
TAU_FINDING = "tau = 0.8 achieves the best or near-best performance on both tasks (Peel Cucumber, Wipe Vase)"

# The paper's claims, in its words, as the claims table quotes them.
CLAIMS = {
    "force_beats_vision": "vision-only policies below 50%; force-aware baselines 63.75% (Table 1)",
    "obs_lt_obs_pre": "Obs 56.25% < Obs+Pre 73.75% (Table 2)",
    "res_lt_full": "Res 67.50% < Obs+Pre+Res 85.00% (Table 2)",
    "full_best": "FAWAM 85.00% best of every row (Tables 1-2)",
    "correction_recovers": "perturbed: w/o correction 3/20, with 16/20 (Table 3)",
    "tau_near_best": TAU_FINDING,
    "full_fastest": "the full model completes tasks faster than all ablated variants (Figure, execution time)",
}


def paper_overall(row: str) -> float | None:
    """The paper's average success rate (0..1) of a row, from Table 1, 2 or 3."""
    for table in (TABLE1, TABLE2):
        if row in table:
            return table[row][1] / 100.0
    if row in TABLE3:
        return sum(TABLE3[row]) / (PAPER_PERTURB_TRIALS * len(TABLE3[row]))
    return None


def paper_per_task(row: str) -> tuple[tuple, int] | None:
    """(successes per task, trials per task) of a row in the paper, or None."""
    for table, n in ((TABLE1, PAPER_TRIALS), (TABLE2, PAPER_TRIALS)):
        if row in table:
            return table[row][0], n
    if row in TABLE3:
        return TABLE3[row], PAPER_PERTURB_TRIALS
    return None
