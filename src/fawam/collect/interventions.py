"""Intervention data: a chunk policy runs in the runtime loop with the simulated operator as its
command hook (SPEC 2-3; paper Sec. 3.3 "Correction Dataset Collection"), recorded into the
episode store, resumably (fawam.collect.pool).

    fawam collect --interventions --policy scripted:noisy --task peel_cucumber --episodes 20
    fawam collect --interventions --policy runs/small/action/final --preset small

The policy runs through `fawam.runtime.ControlLoop` exactly as in deployment: 120 Hz commands
through the default safety layer, one chunk per second (T = 30 steps at 30 Hz), in the ideal
simulation mode (inference is free in simulated time, so every chunk applies at its step 0). The
operator (fawam.sim.operator) watches the true contact and corrects the commands once per 30 Hz
step: by default the recovering operator (fawam.sim.recovery: it takes over as the task's
force-feedback expert), `operator="press"` the one that trims the press along the normal
(fawam.sim.operator). The policy is a FawamPolicy checkpoint directory, or `scripted:<mode>`
(fawam.policies.load; `scripted:noisy` by default). Episode i of a task uses env seed first_seed + i (default first
seed fawam.presets.INTERVENTION_FIRST_SEED = 500000, far from the demonstrations' 0.. and the
evaluation's 1000000..) and goes to root/<task>/episode_<i>/ (default root data/interventions,
never the demonstrations' store). `--preset` sets presets.INTERVENTION_EPISODES per task (small
and paper: the paper's 20; tiny: 2).

An intervention episode is a demonstration episode (fawam.data.store) with, per 30 Hz frame,

    frames/action            the command handed to the safety layer (corrected), clipped to the
                             workspace; the safety layer's per-tick limits act below it
    frames/base_action       the policy's command                                    [T, 6]
    frames/corrected_action  the operator's command (= base_action where gate = 0)   [T, 6]
    frames/residual          corrected_action - base_action: the residual target     [T, 6]
    frames/gate              1 inside interventions, 0 elsewhere                     [T] uint8
    frames/operator_phase    0 idle, 1 waiting (reaction delay), 2 holding, 3 easing [T] uint8
    frames/base_wrench       the policy's predicted wrench for that step (0 if none) [T, 6]
    frames/chunk_step        index of the step within its chunk                      [T] int16
    frames/corrector_active  a learned corrector in the loop (`corrector`) had its residual in the
                             command the operator saw                                 [T] uint8

and a 1 Hz group `chunks` (t_s of the chunk's observation, start_frame: the frame it began
applying at, whose step is frames/chunk_step [C]; actions [C, T, 6], wrenches [C, T, 6]) holding
every chunk as the runtime applied it, so a training sample sees exactly what the corrector sees
at runtime (fawam.policies.residual_corrector.corrector_features). meta.json adds kind =
"intervention", the policy spec, the operator's config, seed and its interventions (onset,
reaction, kind, end).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass

import numpy as np

from fawam.collect.pool import collect_episodes, summary_notes
from fawam.presets import INTERVENTION_FIRST_SEED
from fawam.suite import DEFAULT_SUITE_VERSION

DEFAULT_ROOT = "data/interventions"


# ---- recording from the loop ---------------------------------------------------------------------

class InterventionRecorder:
    """A command hook around the operator that records the episode: each call ends the frame
    before it (its 120 Hz ticks from SimRobot.last_step()) and opens the next one, with the
    base command, the operator's command and label, and the chunk it came from."""

    def __init__(self, robot, recorder, operator=None):
        self.robot, self.recorder, self.operator = robot, recorder, operator

    def reset(self) -> None:
        if self.operator is not None:
            self.operator.reset()
        self.recorder(None, None, self.robot.reset_info)
        self.chunks = {"t_s": [], "start_frame": [], "actions": [], "wrenches": []}
        self.has_wrench, self._chunk_id, self._frames, self._open = True, None, 0, None

    def on_command(self, command, state, step):
        self._close()
        if step.base is None or step.obs is None:
            raise RuntimeError(f"frame {self._frames}: no chunk action or no observation (chunk {step.chunk_id}, "
                               f"step {step.chunk_step}); the policy must cover every step")
        out = self.operator.on_command(command, state, step) if self.operator is not None else None
        corrected = np.array(out if out is not None else command, dtype=np.float64)
        if step.chunk_id != self._chunk_id:
            self._chunk_id = step.chunk_id
            self.has_wrench &= step.chunk_wrenches is not None
            self.chunks["t_s"].append(float(step.chunk_obs_t_s))
            self.chunks["start_frame"].append(self._frames)
            self.chunks["actions"].append(np.array(step.chunk_actions))
            self.chunks["wrenches"].append(np.zeros_like(step.chunk_actions) if step.chunk_wrenches is None
                                           else np.array(step.chunk_wrenches))
        base = np.array(step.base, dtype=np.float64)
        bw = np.zeros(6) if step.chunk_wrenches is None else np.array(step.chunk_wrenches[step.chunk_step])
        phase = self.operator.phase if self.operator is not None else 0
        active = command is not None and not np.array_equal(np.asarray(command, dtype=np.float64), base)
        self._open = (step.obs, corrected, {"base_action": base, "corrected_action": corrected,
                                            "residual": corrected - base, "gate": np.uint8(out is not None),
                                            "operator_phase": np.uint8(phase), "base_wrench": bw,
                                            "chunk_step": np.int16(step.chunk_step),
                                            "corrector_active": np.uint8(active)})
        return out

    def _close(self) -> None:
        if self._open is not None:
            obs, action, extra = self._open
            self.recorder(obs, action, self.robot.last_step(), **extra)
            self._frames += 1
            self._open = None

    def episode(self, meta: dict | None = None) -> dict:
        """The episode dict (after the rollout): frames and wrench, the 1 Hz `chunks` group and
        the intervention fields of meta.json."""
        self._close()                    # the frame the episode ended in
        episode = self.recorder.episode()
        ch = {k: np.asarray(v) for k, v in self.chunks.items()}
        episode["rates_hz"]["chunks"] = 1.0
        episode["streams"]["chunks"] = {"t_s": ch["t_s"], "start_frame": ch["start_frame"].astype(np.int64),
                                        "actions": ch["actions"], "wrenches": ch["wrenches"]}
        gate = episode["streams"]["frames"]["gate"]
        episode["meta"].update({"kind": "intervention", "predicted_wrench": bool(self.has_wrench),
                                "chunk_len": int(ch["actions"].shape[1]), "intervention_frames": int(gate.sum()),
                                "intervention_fraction": float(gate.mean()), **(meta or {})})
        return episode


def run_intervention_episode(env, policy, seed: int, operator=None, corrector=None, config=None,
                             recorder_kw: dict | None = None):
    """One episode of `policy` through the runtime loop with `operator` as its command hook,
    recorded. Returns (episode dict, rollout). `corrector` (default none) and `config` (default
    RuntimeConfig()) go to the loop as they would in deployment."""
    from fawam.data.recorder import Recorder
    from fawam.runtime import ControlLoop
    from fawam.suite import CONTROL_HZ, WRENCH_HZ
    from fawam.sim.robot_io import SimRobot

    robot = SimRobot(env)
    hook = InterventionRecorder(robot, Recorder(env, seed=seed, wrench_hz=WRENCH_HZ, frame_hz=CONTROL_HZ,
                                                **(recorder_kw or {})), operator)
    with ControlLoop(robot, policy, corrector, config, hook=hook) as loop:
        rollout = loop.run(seed=seed)
    return hook.episode(), rollout


# ---- one episode into the store -------------------------------------------------------------------

class _Envs:
    """A worker's environments, nominal and perturbed, each made on first use."""

    def __init__(self, job: InterventionJob):
        self.job, self.envs = job, {}

    def __call__(self, perturbed: bool):
        from fawam.sim import make_env

        if perturbed not in self.envs:
            j = self.job
            self.envs[perturbed] = make_env(j.task, render=j.images, image_width=j.image_width,
                                            image_height=j.image_height, perturbation=perturbed,
                                            suite_version=j.suite_version)
        return self.envs[perturbed]

    def close(self) -> None:
        for env in self.envs.values():
            env.close()


@dataclass(frozen=True)
class InterventionJob:
    task: str
    root: str
    policy: str                # "scripted:<mode>" or a checkpoint directory
    first_seed: int
    perturbed_from: int | None  # episodes from this index on run under the task's perturbation (None: none)
    images: bool
    image_width: int
    image_height: int
    provenance: dict
    suite_version: str = DEFAULT_SUITE_VERSION
    operator: str = "recovery"  # fawam.sim.recovery.OPERATORS
    corrector: str | None = None  # a corrector checkpoint in the loop (a later round of interventions)

    def perturbed(self, index: int) -> bool:
        return self.perturbed_from is not None and index >= self.perturbed_from

    def make_env(self):
        return _Envs(self)

    def run_episode(self, envs, index: int) -> dict:
        return collect_intervention_episode(envs(self.perturbed(index)), self, index)

    def expected_meta(self, index: int) -> dict:
        from fawam.sim.recovery import operator_id

        return {"kind": "intervention", "seed": self.first_seed + index, "policy": self.policy,
                "perturbation": self.perturbed(index), "suite_version": self.suite_version,
                "operator_kind": self.operator, "operator_id": operator_id(self.operator), "corrector": self.corrector}

    def summary_extra(self, metas: list[dict]) -> dict:
        return {"policy": self.policy,
                "with_interventions": sum(m.get("operator", {}).get("interventions", 0) > 0 for m in metas),
                "intervention_frames": sum(int(m.get("intervention_frames", 0)) for m in metas),
                "frames": sum(int(m.get("num_frames", 0)) for m in metas)}


def collect_intervention_episode(env, job: InterventionJob, index: int) -> dict:
    """Run episode `index` with the operator and write it; return its summary record."""
    import mujoco

    from fawam.data.store import write_episode
    from fawam.policies.load import load_policy, policy_chunk_len
    from fawam.runtime import RuntimeConfig
    from fawam.sim.operator import operator_seed
    from fawam.sim.recovery import make_operator, operator_id

    seed = job.first_seed + index
    t0 = time.perf_counter()
    operator = make_operator(job.operator, env, seed=operator_seed(seed))
    op_cfg = operator.cfg
    corrector = None
    if job.corrector:
        from fawam.policies.residual_corrector import LearnedCorrector

        corrector = LearnedCorrector.from_pretrained(job.corrector)
    meta = {"task": job.task, "kind": "intervention", "policy": job.policy, "operator_kind": job.operator,
            "operator_id": operator_id(job.operator), "corrector": job.corrector,
            "provenance": {**job.provenance, "mujoco_version": mujoco.__version__},
            "operator": {"config": op_cfg.to_dict(), "seed": operator_seed(seed)}}
    # The loop asks for a chunk once the last one is spent (1 s at the paper's 30 actions; a
    # shorter-chunk checkpoint, the `tiny` preset's, replans sooner: every step needs an action).
    config = RuntimeConfig(chunk_len=policy_chunk_len(job.policy))
    episode, _ = run_intervention_episode(env, load_policy(job.policy, env), seed, operator, corrector=corrector,
                                          config=config, recorder_kw={"index": index, "meta": meta})
    t_sim = time.perf_counter() - t0
    summary = operator.summary()
    episode["meta"]["operator"] = {**meta["operator"], **summary}
    path = write_episode(job.root, episode)
    m = episode["meta"]
    return {"index": index, "seed": seed, "success": m["success"], "failure_reason": m["failure_reason"],
            "duration_s": m["duration_s"], "interventions": summary["interventions"],
            "intervention_fraction": m["intervention_fraction"], "sim_s": t_sim,
            "write_s": time.perf_counter() - t0 - t_sim, "path": str(path)}


# ---- the collection --------------------------------------------------------------------------------

def collect_interventions(task: str, episodes: int, root: str | os.PathLike = DEFAULT_ROOT,
                          policy: str = "scripted:noisy", workers: int = 1, first_seed: int = INTERVENTION_FIRST_SEED,
                          perturbation: bool = False, images: bool | None = None, image_width: int = 128,
                          image_height: int = 96, progress: bool = True, repair: bool = False,
                          perturbed_episodes: int = 0, suite_version: str | None = None,
                          operator: str = "recovery", corrector: str | None = None) -> dict:
    """Collect intervention episodes 0..episodes + perturbed_episodes - 1 of `task` under `root`,
    skipping complete ones (`repair`: damaged ones are removed and collected again): the first
    `episodes` under nominal conditions (all perturbed with `perturbation`), the
    `perturbed_episodes` after them under the task's mid-episode perturbation. `images` defaults
    to what the policy needs (a checkpoint reads them, a scripted policy not). `suite_version`
    defaults to the policy's training suite (a scripted policy: the default suite); a checkpoint
    runs only in the suite it was trained on. `corrector`: a corrector checkpoint that runs in the
    loop while the operator watches (a later round of interventions, HG-DAgger style: the operator
    corrects the policy as corrected, and the frames where the corrector acted and the operator
    let it are not labels, fawam.train.residual)."""
    if corrector:
        from fawam.policies.load import existing_checkpoint

        corrector = str(existing_checkpoint(corrector, "corrector"))
    from fawam.data.store import provenance
    from fawam.policies.load import parse_policy_spec, policy_image_size, policy_suite_version
    from fawam.sim import TASKS

    from fawam.sim.recovery import OPERATORS

    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; valid: {list(TASKS)}")
    if operator not in OPERATORS:
        raise ValueError(f"unknown operator {operator!r}; valid: {list(OPERATORS)}")
    if parse_policy_spec(policy)[0] == "checkpoint":
        image_width, image_height = policy_image_size(policy)       # or the error of a missing checkpoint
        if images is False:
            raise ValueError("a checkpoint policy reads images: collection with it renders them")
        images = True
    if episodes < 0 or perturbed_episodes < 0:
        raise ValueError(f"episodes ({episodes}) and perturbed_episodes ({perturbed_episodes}) must be >= 0")
    trained = policy_suite_version(policy)
    suite_version = suite_version or trained or DEFAULT_SUITE_VERSION
    if trained is not None and suite_version != trained:
        raise ValueError(f"the policy {policy} was trained on suite {trained}: its interventions run there, "
                         f"not on {suite_version}")
    perturbed_from = 0 if perturbation else (episodes if perturbed_episodes else None)
    job = InterventionJob(task, str(root), policy, first_seed, perturbed_from, bool(images), image_width,
                          image_height, provenance(), suite_version, operator, corrector)
    return collect_episodes(job, episodes + perturbed_episodes, workers, progress=progress,
                            desc=f"{task} interventions", fmt=format_summary, repair=repair)


def format_summary(s: dict) -> str:
    fails = ", ".join(f"{k} {v}" for k, v in s["failures"].items()) or "none"
    frac = s["intervention_frames"] / s["frames"] if s["frames"] else 0.0
    lines = [f"{s['task']} [{s['policy']}]: {s['complete']}/{s['requested']} complete ({s['collected']} new, "
             f"{s['skipped']} skipped), {s['successes']} successes, failures: {fails}, "
             f"{s['with_interventions']} with interventions, {frac:.0%} of frames corrected, wall {s['wall_s']:.1f} s"
             + (" [interrupted]" if s["interrupted"] else "")]
    return "\n".join(lines + summary_notes(s))
