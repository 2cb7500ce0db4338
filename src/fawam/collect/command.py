"""`fawam collect`: what one invocation asks for, and running it (the CLI's options are these fields).

    fawam collect --preset small --root data/demos                    # every task, COLLECT_PRESETS
    fawam collect --task erase_whiteboard --task wipe_vase --episodes 90 --workers 2
    fawam collect --interventions --policy scripted:noisy --task wipe_vase --episodes 20
    fawam collect --interventions --policy runs/small/action/final --preset small

Demonstrations go to --root (fawam.collect.demos), intervention episodes to --intervention-root
(fawam.collect.interventions); both are resumable: the same command run again collects only what
is missing. The exit status is 0 when every requested episode is complete and intact, 130 when
interrupted, 1 when an episode failed or the store holds damaged episodes (named on stderr; run
again with --repair to remove and collect them again), 2 for bad options or a store that cannot
be written (checked before any episode runs).
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass, field
from pathlib import Path

from fawam.collect import demos, interventions
from fawam.collect.demos import DEFAULT_ROOT as DEMOS_ROOT      # by name: the field `interventions` hides the module
from fawam.collect.interventions import DEFAULT_ROOT as INTERVENTIONS_ROOT
from fawam.sim.recovery import OPERATORS
from fawam.presets import (COLLECT_PRESETS, INTERVENTION_EPISODES, INTERVENTION_FIRST_SEED,
                           INTERVENTION_PERTURBED_EPISODES, get_preset)
from fawam.sim.experts import EXPERT_MODES
from fawam.suite import DEFAULT_SUITE_VERSION, SUITE_VERSIONS, TASK_NAMES


def _help(text: str, **more) -> dict:
    return {"help": text, **more}


@dataclass
class CollectCommand:
    """What every collection asks: which episodes, where, and how they are recorded."""

    preset: str | None = field(default=None, metadata=_help(
        "episodes per task and image size from presets.COLLECT_PRESETS (with --interventions: "
        "INTERVENTION_EPISODES nominal + INTERVENTION_PERTURBED_EPISODES perturbed), for every task unless --task",
        choices=tuple(COLLECT_PRESETS)))
    tasks: tuple[str, ...] | None = field(default=None, metadata=_help(
        "task name (repeatable; default with --preset: all)", flag="task", action="append", choices=TASK_NAMES))
    episodes: int | None = field(default=None, metadata=_help(
        "episodes per task (with --task; with --preset it wins over the preset's count)"))
    root: str = field(default=DEMOS_ROOT, metadata=_help("episode store of the demonstrations", aliases=("--out",)))
    first_seed: int | None = field(default=None, metadata=_help(
        "env seed of episode 0 (default 0; with --interventions presets.INTERVENTION_FIRST_SEED)"))
    workers: int = field(default=2, metadata=_help("worker processes"))
    mode: str = field(default="privileged", metadata=_help("scripted expert mode", choices=EXPERT_MODES))
    suite_version: str | None = field(default=None, metadata=_help(
        f"the suite: v1 (the FR3 arm) or v0 (the floating tool); default {DEFAULT_SUITE_VERSION} (interventions: "
        "the policy's training suite)", choices=SUITE_VERSIONS))
    image_width: int = field(default=128, metadata=_help("camera image width in pixels"))
    image_height: int = field(default=96, metadata=_help("camera image height in pixels"))
    perturbation: bool = field(default=False, metadata=_help("apply the task's mid-episode perturbation"))
    action_noise_m: float = field(default=0.0, metadata=_help(
        "demonstrations: std (m) of the drift injected into the executed expert position, the expert's own "
        "command stays the label (DART; default 0: none)"))
    progress: bool = field(default=True, metadata=_help("progress bar and per-task summary while collecting"))
    json: str | None = field(default=None, metadata=_help("write the per-task summaries here"))
    repair: bool = field(default=False, metadata=_help(
        "remove damaged episodes (EpisodeStore.verify) of the requested range and collect them again"))


@dataclass
class InterventionOptions:
    """What only `fawam collect --interventions` reads (its own group in --help)."""

    interventions: bool = field(default=False, metadata=_help(
        "collect intervention episodes: the policy runs, the simulated operator corrects it"))
    policy: str = field(default="scripted:noisy", metadata=_help(
        "chunk policy: a policy checkpoint directory (FAWAM or a VLA baseline) or scripted:<mode>"))
    intervention_root: str = field(default=INTERVENTIONS_ROOT, metadata=_help(
        "episode store of intervention episodes (never the demonstrations')"))
    images: bool | None = field(default=None, metadata=_help(
        "render and store camera images (default: what the policy needs; a checkpoint reads them)"))
    perturbed_episodes: int | None = field(default=None, metadata=_help(
        "episodes per task under the task's perturbation after the nominal ones (default: the preset's "
        "INTERVENTION_PERTURBED_EPISODES with --preset, else 0)"))
    corrector: str | None = field(default=None, metadata=_help(
        "a corrector checkpoint in the loop while the operator watches (a later round of interventions)"))
    operator: str = field(default="recovery", metadata=_help(
        "the simulated operator: recovery (takes over as the force-feedback expert, fawam.sim.recovery) or "
        "press (trims the press along the surface normal, fawam.sim.operator)", choices=OPERATORS))


def run(cmd: CollectCommand, iv: InterventionOptions) -> int:
    """Collect what `cmd` (and, with iv.interventions, `iv`) asks; returns the exit status."""
    if cmd.preset is None and (not cmd.tasks or cmd.episodes is None):
        raise ValueError("give --preset, or --task and --episodes")
    if iv.interventions:
        summaries, fmt = _interventions(cmd, iv), interventions.format_summary
    else:
        summaries, fmt = _demos(cmd), demos.format_summary
    return _report(summaries, cmd, fmt)


def _each_task(tasks, collect_task) -> dict[str, dict]:
    out = {}
    for task in tasks:
        out[task] = collect_task(task)
        if out[task]["interrupted"]:
            break
    return out


def _demos(cmd: CollectCommand) -> dict[str, dict]:
    if cmd.preset:
        return demos.collect_preset(cmd.preset, cmd.tasks, cmd.root, workers=cmd.workers, progress=cmd.progress,
                                    mode=cmd.mode, repair=cmd.repair, action_noise_m=cmd.action_noise_m,
                                    suite_version=cmd.suite_version or DEFAULT_SUITE_VERSION, episodes=cmd.episodes)
    return _each_task(cmd.tasks, lambda task: demos.collect(
        task, cmd.episodes, cmd.root, workers=cmd.workers, first_seed=cmd.first_seed or 0, mode=cmd.mode,
        image_width=cmd.image_width, image_height=cmd.image_height, perturbation=cmd.perturbation,
        progress=cmd.progress, repair=cmd.repair, action_noise_m=cmd.action_noise_m,
        suite_version=cmd.suite_version or DEFAULT_SUITE_VERSION))


def _interventions(cmd: CollectCommand, iv: InterventionOptions) -> dict[str, dict]:
    # An explicit --episodes wins over the preset's count (the preset still gives the rest).
    episodes = cmd.episodes if cmd.episodes is not None else get_preset(INTERVENTION_EPISODES, cmd.preset)
    perturbed = iv.perturbed_episodes
    if perturbed is None:
        perturbed = get_preset(INTERVENTION_PERTURBED_EPISODES, cmd.preset) if cmd.preset else 0
    first_seed = INTERVENTION_FIRST_SEED if cmd.first_seed is None else cmd.first_seed
    return _each_task(cmd.tasks or TASK_NAMES, lambda task: interventions.collect_interventions(
        task, episodes, iv.intervention_root, policy=iv.policy, workers=cmd.workers, first_seed=first_seed,
        perturbation=cmd.perturbation, images=iv.images, image_width=cmd.image_width,
        image_height=cmd.image_height, progress=cmd.progress, repair=cmd.repair, perturbed_episodes=perturbed,
        suite_version=cmd.suite_version, operator=iv.operator, corrector=iv.corrector))


def _report(summaries: dict, cmd: CollectCommand, fmt) -> int:
    """Print (if the progress bar did not) and save the per-task summaries; name damaged episodes
    on stderr; the exit status."""
    if not cmd.progress:  # with progress on, the collection printed each summary already
        for s in summaries.values():
            print(fmt(s))
    if cmd.json:
        Path(cmd.json).write_text(json.dumps(summaries, indent=1))
    if any(s["interrupted"] for s in summaries.values()):
        return 130
    damaged = [p for s in summaries.values() for p in s["damaged"]]
    if damaged:
        print(f"fawam collect: {len(damaged)} damaged episode(s), not complete: {', '.join(damaged)}; the same "
              "command with --repair removes those below --episodes and collects them again", file=sys.stderr)
    return 1 if damaged or any(s["errors"] for s in summaries.values()) else 0
