"""What can stop the arm under the loop, named for the event log (fawam.robots.franka.robot).

    reflex            libfranka's ControlException: a reflex (collision, joint or torque limit, ...)
    connection_lost   NetworkException (franky) / libfranka's "Net Exception": no UDP state for 1 s
    state_stale       the 1 kHz state stream stopped advancing for `stale_state_s` (the connection
                      may still be open; libfranka would notice a dead one only after 1 s)
    control_lost      the motion ended without an exception (stopped from elsewhere, user stop)
    robot_error       any other exception from franky

Each becomes the safety layer's hold: the robot stops producing new samples, so the runtime's
safety layer (fawam.runtime.safety, rule 2 "wrench_stale") holds the last command and logs it;
`status()` then reports the fault (its kind, message, time and the recovery tried) and, after
`fault_hold_s`, done, which ends the rollout with the fault in the `rollout_end` event and the summary.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass


@dataclass
class Fault:
    kind: str
    message: str
    t_s: float
    recovery: str | None = None      # None: not tried (auto_recover off); else what happened

    def to_dict(self) -> dict:
        return asdict(self)


def classify(exc: BaseException, franky) -> str:
    """The fault kind of an exception raised by franky (`franky` is the imported module)."""
    network = tuple(c for c in (getattr(franky, "NetworkException", None),) if c is not None)
    control = tuple(c for c in (getattr(franky, "ControlException", None),) if c is not None)
    if network and isinstance(exc, network) or "Net Exception" in str(exc) or "UDP receive" in str(exc):
        return "connection_lost"
    if control and isinstance(exc, control):
        return "reflex"
    return "robot_error"
