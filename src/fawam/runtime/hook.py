"""The command hook: a person (or a simulated one) at the leader arm, between the policy and the
safety layer (paper Sec. 3.3 "Correction Dataset Collection"; SPEC 3).

On every action-step boundary (30 Hz) the loop calls

    replacement = hook.on_command(command, state, step)

with `command` the command it is about to send for the step (base + gated residual, before the
safety layer; None when no chunk covers the step and the safety layer holds), `state` what the
robot reports of itself (`robot.status()`) and `step` the loop's view of the step (`StepView`).
The hook returns the command to send instead, held for the step's ticks (a leader arm is read
at the action rate), or None to leave the command as it is. `hook.reset()` starts an episode,
after the robot's reset. The safety layer filters whatever a hook sends.

The simulated intervention operator (fawam.sim.operator) is such a hook, and so is the
intervention recorder wrapped around it (fawam.collect.interventions); both fit structurally.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class StepView:
    """The loop at the start of one action step."""

    tick: int                          # wrench tick of the step's start
    t_s: float                         # the loop clock then
    obs: Mapping[str, Any] | None      # the frame observed at this tick (None if the camera failed)
    chunk_id: int                      # the active chunk (-1: none yet)
    chunk_step: int                    # its step now (-1: no chunk)
    chunk_actions: np.ndarray | None   # [T, 6] the active chunk, as applied (read-only)
    chunk_wrenches: np.ndarray | None  # [T, 6] its predicted wrench, or None
    chunk_obs_t_s: float | None        # loop clock of the observation the chunk was computed from
    base: np.ndarray | None            # [6] the chunk's action for this step (None past its end)


@runtime_checkable
class CommandHook(Protocol):
    def reset(self) -> None:
        """A new episode starts (the robot has been reset)."""

    def on_command(self, command: np.ndarray | None, state: Mapping[str, Any],
                   step: StepView) -> np.ndarray | None:
        ...


def checked_command(hook, out) -> np.ndarray | None:
    """A hook's replacement as a float64 [6] command, or None (no replacement); anything else is an error."""
    if out is None:
        return None
    a = np.asarray(out, dtype=np.float64)
    if a.shape != (6,) or not np.all(np.isfinite(a)):
        raise ValueError(f"command hook {type(hook).__name__} returned {out!r}, not a finite [6] command")
    return a
