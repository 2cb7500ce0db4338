"""The runtime (SPEC 6): the multi-rate closed loop between a chunk policy, the residual
corrector, the safety layer and a robot.

    robot.py      the robot interface (a Protocol; the simulator's SimRobot fits it structurally)
    policy.py     the chunk-policy interface, the asynchronous inference worker, trivial policies
    corrector.py  the corrector interface, its inputs (CorrectorInputs), NullCorrector, the gate
    hook.py       the command hook (an operator between the policy and the safety layer)
    safety.py     bounds, motion limits, wrench limit with back-off, holds, residual cap
    events.py     the JSON-lines event log
    config.py     RuntimeConfig: rates, gate threshold, latency mode, chunk deadline
    timing.py     when a chunk in flight arrives or misses its deadline, in the three time modes
    sensing.py    the 120 Hz sample window, the predicted wrench aligned to it, the corrector's inputs
    loop.py       ControlLoop: 120 Hz wrench, 30 Hz frames, 10..120 Hz corrector, a chunk per second
    trace.py      the rollout's per-tick trace
    summary.py    the rollout's summary.json, Rollout
    protocol.py   the policy server's wire format (openpi's msgpack-numpy over a websocket)
    remote.py     RemotePolicy: a chunk policy that asks a policy server (fawam.serving); import it
                  from its module (it needs websockets and msgpack, the loop does not)
"""

from fawam.runtime.config import RuntimeConfig
from fawam.runtime.corrector import Corrector, CorrectorInputs, NullCorrector
from fawam.runtime.events import EventLog, read_events
from fawam.runtime.hook import CommandHook, StepView
from fawam.runtime.loop import ControlLoop, Rollout
from fawam.runtime.policy import ChunkPolicy, ConstantPolicy, PolicyHungError, ReplayPolicy
from fawam.runtime.robot import Robot, WrenchSample
from fawam.runtime.safety import SafetyConfig, SafetyLayer

__all__ = ["ChunkPolicy", "CommandHook", "ConstantPolicy", "ControlLoop", "Corrector", "CorrectorInputs", "EventLog",
           "NullCorrector", "PolicyHungError", "ReplayPolicy", "Robot", "Rollout", "RuntimeConfig", "SafetyConfig",
           "SafetyLayer", "StepView", "WrenchSample", "read_events"]
