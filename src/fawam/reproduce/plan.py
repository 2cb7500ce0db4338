"""The reproduction as an ordered list of steps, each one existing command on one artifact.

    plan = build_plan(cmd)          # [Step], dependencies before their dependants
    select(plan, ("eval",))         # the steps `--only eval` runs

A step is one of: `collect` (the demonstrations), `train` (a stage, variant or corrector into
runs/<name>), `interventions` (the simulated operator correcting a trained base), `eval` (one
`fawam eval` directory, one row of a table) and `trace` (one drawn rollout for the wrench
figure). Every variant trains on the same demonstrations, seeds and steps x batch: the preset's
action budget, which the VLA baselines must share (`build_plan` refuses a preset where they do
not, rather than train a baseline on less). The layout under --out:

    data/demos_<mode>/                       demonstrations (fawam collect)
    data/interventions_<base>/               the operator correcting runs/<base>/final
    runs/<name>/final                        checkpoints (fawam train)
    eval/<row>/eval_info.json                one row of a table (fawam eval)
    trace/                                   the drawn rollout behind figures/wrench_trace.png
    stages.json, report.md, figures/
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

from fawam.presets import COLLECT_PRESETS, INTERVENTION_EPISODES, INTERVENTION_PERTURBED_EPISODES, get_preset
from fawam.runtime.config import RuntimeConfig
from fawam.suite import TASK_NAMES, WRENCH_HZ
from fawam.train.table import stage_entry

TAU_SWEEP = (0.0, 0.2, 0.5, 0.8, 0.99)          # paper Appendix, "Residual Activation Threshold"
HEADLINE_TAU = RuntimeConfig.tau               # the paper's tau (0.8); its row is the `fawam` row itself
TAU_TASKS = ("peel_cucumber", "wipe_vase")      # the tasks the paper sweeps tau on
PAPER_CORRECTOR_HZ = RuntimeConfig.corrector_hz   # 10 Hz
FAST_CORRECTOR_HZ = WRENCH_HZ                   # beyond the paper: the corrector at the wrench rate (120 Hz)
TRACE_TASKS = ("wipe_vase", "peel_cucumber", "erase_whiteboard", "pivot_box")   # first one run is drawn


@dataclass(frozen=True)
class TrainSpec:
    """One `fawam train` into runs/<name>: the stage and the TrainCommand fields that make the variant."""

    stage: str                         # ae | video | action | vla | residual
    fields: dict = field(default_factory=dict)
    intervention_base: str | None = None      # residual: data/interventions_<base>
    force_encoder: str | None = None          # residual: a run name whose final/ gives c_t, or "fresh"


@dataclass(frozen=True)
class EvalSpec:
    """One `fawam eval` into eval/<name>: a policy (run name or scripted:<mode>) and its conditions."""

    policy: str
    corrector: str | None = None       # a residual run name
    tasks: tuple = TASK_NAMES
    trials: int = 20
    perturbation: bool = False
    tau: float = HEADLINE_TAU
    latency_aware: bool = False
    corrector_hz: float = PAPER_CORRECTOR_HZ


@dataclass(frozen=True)
class Step:
    name: str
    kind: str                          # collect | train | interventions | eval | trace
    label: str
    groups: tuple = ()                 # names --only accepts besides the step's own
    needs: tuple = ()                  # step names whose artifacts this one reads
    spec: object = None
    units: float = 1.0                 # work in the step's own unit (samples, episodes, epochs): the ETA
    rate_key: str = ""                 # steps with one rate_key share a measured seconds-per-unit
    seed: int = 0                      # the training seed index (--train-seeds): 0 is the layout above
    base: str = ""                     # for seed k > 0, the seed-0 step's name this one repeats

    @property
    def row(self) -> str:
        """The step's name without its training-seed suffix (run and row directories use it)."""
        return self.base or self.name


# ---- the rows of the paper's tables -----------------------------------------------------------------

# (row, label, policy run, corrector run): Table 1, in the paper's order.
MAIN_ROWS = (("pi05", "pi0.5 (pi-style VLA)", "vla_none", None), ("ge_act", "GE-Act", "ge_act", None),
             ("forcevla", "ForceVLA-style", "vla_forcevla", None), ("tavla", "TA-VLA-style", "vla_tavla", None),
             ("fawam_base", "FAWAM w/o Res", "action", None), ("fawam", "FAWAM", "action", "residual"))
REFERENCE_ROWS = tuple((f"scripted_{m}", f"scripted:{m}", f"scripted:{m}", None)
                       for m in ("privileged", "noisy", "noisy_force"))
# Table 2: (Obs, Pre, Res) -> row. The first is GE-Act itself, Obs+Pre is FAWAM w/o Res.
ABLATION_ROWS = (((False, False, False), "ge_act"), ((True, False, False), "obs_only"),
                 ((True, True, False), "fawam_base"), ((False, False, True), "res_only"),
                 ((True, True, True), "fawam"))
# Where c_t enters the decoder (`--force-entry-rows`, beyond the paper): the FAWAM base (AdaLN
# offsets, the paper's) against c_t as a token (TA-VLA's way) and both, without a corrector.
FORCE_ENTRY_ROWS = (("fawam_base", "FAWAM w/o Res: c_t as AdaLN offsets (paper)", "action", "adaln"),
                    ("fawam_base_token", "FAWAM w/o Res: c_t as a token", "action_token", "token"),
                    ("fawam_base_both", "FAWAM w/o Res: c_t as offsets and a token", "action_both", "both"))
EXTRA_ABLATION_ROWS = (("obs_only", "Obs (force observation only)", "obs_only", None),
                       ("res_only", "Res (GE-Act + residual-only corrector)", "ge_act", "residual_res_only"))


def tau_row(tau: float) -> str:
    return "fawam" if tau == HEADLINE_TAU else f"fawam_tau{tau:g}"


# ---- the plan ------------------------------------------------------------------------------------

def paths(out: str | Path, mode: str) -> dict[str, Path]:
    out = Path(out)
    return {"out": out, "demos": out / "data" / f"demos_{mode}", "runs": out / "runs", "eval": out / "eval",
            "trace": out / "trace", "figures": out / "figures", "ledger": out / "stages.json",
            "report": out / "report.md", "results": out / "results.json"}


def seed_root(out: str | Path, seed: int = 0) -> Path:
    """Where training seed `seed`'s runs, interventions and evaluations live: --out itself for
    seed 0 (a one-seed reproduction's layout), <out>/seed<k>/ for the others."""
    return Path(out) if seed == 0 else Path(out) / f"seed{seed}"


def interventions_root(out: str | Path, base: str, seed: int = 0) -> Path:
    return seed_root(out, seed) / "data" / f"interventions_{base}"


def seeded(name: str, seed: int) -> str:
    return name if seed == 0 else f"{name}_seed{seed}"


def seed_copies(steps: list[Step], seed: int) -> list[Step]:
    """Training seed `seed`'s repeat of every learned step: each training, the interventions on its
    bases and the evaluations of learned rows (the demonstrations, the scripted rows and the drawn
    trace are seed 0's alone). Needs point at the same seed's steps."""
    learned = [s for s in steps if s.kind in ("train", "interventions") or (s.kind == "eval" and s.needs)]
    return [replace(s, name=seeded(s.name, seed), base=s.name, seed=seed, groups=(*s.groups, f"seed{seed}"),
                    needs=tuple(n if n == "collect" else seeded(n, seed) for n in s.needs)) for s in learned]


def budget(preset: str, stage: str) -> dict:
    """The steps x batch a training stage gets under `preset` (residual: epochs), by the stage table."""
    return stage_entry(stage).budget(preset)


def _train_steps(preset: str) -> list[Step]:
    action, vla = budget(preset, "action"), budget(preset, "vla")
    if action != vla:
        raise ValueError(f"preset {preset!r}: the VLA baselines' budget {vla} differs from the action stage's "
                         f"{action}; every variant must train with the same steps x batch")

    def train(name, stage, label, needs, groups=(), **kw):
        b = budget(preset, stage)
        units = b["epochs"] if "epochs" in b else b["steps"] * b["batch_size"]
        return Step(name, "train", label, ("train", *groups), needs, TrainSpec(stage, **kw), units, f"train_{stage}")

    no_force = {"use_force_obs": False, "predict_wrench": False}
    return [
        train("ae", "ae", "stage 0: autoencoder", ("collect",)),
        train("video", "video", "stage 1: video world model", ("ae",)),
        train("action", "action", "stage 2: FAWAM decoder (Obs+Pre)", ("video",)),
        train("obs_only", "action", "ablation Obs: force observation, no wrench prediction", ("video",),
              ("ablation",), fields={"predict_wrench": False, "run_name": "obs_only"}),
        train("ge_act", "action", "GE-Act: every force part off", ("video",), ("baselines",),
              fields={**no_force, "run_name": "ge_act"}),
        *[train(f"vla_{f}", "vla", f"VLA baseline ({f})", ("ae",), ("baselines",), fields={"vla_force": f})
          for f in ("none", "forcevla", "tavla")],
    ]


def build_plan(cmd) -> list[Step]:
    """Every step of the reproduction `cmd` (a ReproduceCommand) asks for, in an order that runs
    each step after the ones it needs."""
    p = cmd.preset
    tasks = tuple(cmd.tasks) if cmd.tasks else TASK_NAMES
    demos = get_preset(COLLECT_PRESETS, p).demos_per_task
    n_int, n_pert = get_preset(INTERVENTION_EPISODES, p), get_preset(INTERVENTION_PERTURBED_EPISODES, p)
    steps = [Step("collect", "collect", f"demonstrations ({cmd.mode}, {demos} per task)", ("collect",), (),
                  None, demos * len(tasks), "collect")]
    steps += _train_steps(p)
    if getattr(cmd, "force_entry_rows", False):
        b = budget(p, "action")
        steps += [Step(run, "train", f"stage 2 variant: c_t enters as {entry}", ("train", "force_entry"), ("video",),
                       TrainSpec("action", fields={"force_entry": entry, "run_name": run}),
                       b["steps"] * b["batch_size"], "train_action") for _, _, run, entry in FORCE_ENTRY_ROWS[1:]]
    for base, label in (("action", "FAWAM base"), ("ge_act", "GE-Act base")):
        name = "interventions" if base == "action" else f"interventions_{base}"
        steps.append(Step(name, "interventions", f"operator interventions on the {label} ({n_int} nominal + "
                          f"{n_pert} perturbed per task)", ("interventions",), (base,), base,
                          (n_int + n_pert) * len(tasks), "interventions"))
    epochs = budget(p, "residual")["epochs"]
    steps += [
        Step("residual", "train", "stage 3: FAWAM corrector (full)", ("train", "residual"), ("interventions", "action"),
             TrainSpec("residual", intervention_base="action", force_encoder="action"), epochs, "train_residual"),
        # Res-only (paper App. A.2): the corrector on the GE-Act base, corrected by the operator on
        # that base; GE-Act has no force encoder, so c_t comes from a seeded frozen random one
        # (README, stage 3): FAWAM's trained encoder would carry force training into the row.
        Step("residual_res_only", "train", "ablation Res: residual-only corrector on GE-Act",
             ("train", "residual", "ablation"), ("interventions_ge_act",),
             TrainSpec("residual", {"variant": "res_only"}, intervention_base="ge_act", force_encoder="fresh"),
             epochs, "train_residual"),
    ]
    steps += eval_steps(cmd, tasks)
    trace_task = next(t for t in TRACE_TASKS if t in tasks)
    steps.append(Step("trace", "trace", f"drawn rollout: FAWAM on perturbed {trace_task}", ("trace",),
                      ("action", "residual"), EvalSpec("action", "residual", (trace_task,), 1, perturbation=True),
                      1, "trace"))
    first = world_model_first(steps)  # seed 0's whole run first (its report complete), then each other seed's
    steps = list(first)
    for seed in range(1, getattr(cmd, "train_seeds", 1)):
        steps += seed_copies(first, seed)
    return steps


def world_model_first(steps: list[Step]) -> list[Step]:
    """`steps` with the VLA baselines' trainings, and every step that reads them, moved behind the
    rest: the world-model rows (FAWAM, its ablations, GE-Act, the correctors) are measured as soon as
    stage 2 has trained, about three VLA trainings sooner, and a run stopped in between keeps them.
    Each VLA's rows follow its own training, a training sooner than after all three."""
    trains = [s for s in steps if s.kind == "train" and s.spec.stage == "vla"]
    late = {s.name for s in trains}.union(*(dependants(steps, s.name) for s in trains))
    ordered, placed = [s for s in steps if s.name not in late], set()
    for t in trains:
        placed.add(t.name)
        ordered += [t] + [s for s in steps if s.name in late - placed and s.kind != "train"
                          and set(s.needs) & late <= placed]
        placed |= {s.name for s in ordered}
    return ordered + [s for s in steps if s.name in late - placed]


def _eval(name, label, groups, policy, corrector, spec: EvalSpec) -> Step:
    # A row two tables share (GE-Act, FAWAM w/o Res, FAWAM) is run once and named by each.
    groups = (*groups, *(("ablation",) if name in {r for _, r in ABLATION_ROWS} else ()),
              *(("tau",) if name == tau_row(HEADLINE_TAU) else ()))
    needs = tuple(r for r in (policy, corrector) if r and not r.startswith("scripted:"))
    spec = replace(spec, policy=policy, corrector=corrector)
    # Scripted policies run no network and latency-aware ones pay for inference: timed apart.
    rate = "eval_scripted" if not needs else "eval_latency" if spec.latency_aware else "eval"
    return Step(f"eval_{name}", "eval", label, ("eval", *groups), needs, spec, len(spec.tasks) * spec.trials, rate)


def eval_steps(cmd, tasks: tuple) -> list[Step]:
    base = EvalSpec("", tasks=tasks, trials=cmd.trials)
    perturbed = replace(base, trials=cmd.perturb_trials, perturbation=True)
    out = [_eval(r, lab, ("main",), pol, cor, base) for r, lab, pol, cor in MAIN_ROWS]
    out += [_eval(r, lab, ("reference",), pol, cor, base) for r, lab, pol, cor in REFERENCE_ROWS]
    out += [_eval(r, lab, ("ablation",), pol, cor, base) for r, lab, pol, cor in EXTRA_ABLATION_ROWS]
    out += [_eval("fawam_base_perturb", "FAWAM w/o Res, perturbed", ("perturbation",), "action", None, perturbed),
            _eval("fawam_perturb", "FAWAM, perturbed (corrector 10 Hz)", ("perturbation", "corrector_hz"),
                  "action", "residual", perturbed),
            _eval("fawam_perturb_hz120", "FAWAM, perturbed, corrector 120 Hz", ("corrector_hz",), "action",
                  "residual", replace(perturbed, corrector_hz=FAST_CORRECTOR_HZ))]
    tau_tasks = tuple(t for t in TAU_TASKS if t in tasks)
    if tau_tasks:                # the headline tau is the `fawam` row, already planned
        out += [_eval(tau_row(t), f"FAWAM, tau {t:g}", ("tau",), "action", "residual",
                      replace(base, tasks=tau_tasks, tau=t)) for t in TAU_SWEEP if t != HEADLINE_TAU]
    out += [_eval(f"{r}_latency", f"{lab}, latency-aware", ("latency",), pol, cor, replace(base, latency_aware=True))
            for r, lab, pol, cor in MAIN_ROWS]
    if getattr(cmd, "force_entry_rows", False):      # the first row is fawam_base, planned above
        out += [_eval(r, lab, ("force_entry",), run, None, base) for r, lab, run, _ in FORCE_ENTRY_ROWS[1:]]
    return out


def dependants(plan: list[Step], name: str) -> set[str]:
    """The steps that read `name`'s artifact, directly or through others."""
    out: set[str] = set()
    for s in plan:                  # plan order: a step comes after everything it needs
        if name in s.needs or out & set(s.needs):
            out.add(s.name)
    return out


# ---- --only --------------------------------------------------------------------------------------

def names(plan: list[Step]) -> set[str]:
    return {s.name for s in plan} | {g for s in plan for g in s.groups}


def all_names() -> set[str]:
    """Every step and group name any plan has (the tau steps need a tau task among --tasks)."""
    from types import SimpleNamespace

    full = SimpleNamespace(preset="tiny", tasks=None, mode="noisy_force", trials=1, perturb_trials=1)
    return names(build_plan(full))


def with_needs(plan: list[Step], selected: list[Step]) -> list[Step]:
    """`selected` and every step it rests on, in plan order: what is complete is skipped when run,
    and what is missing (a fresh machine) is rebuilt rather than left blocking the selection."""
    wanted = {s.name for s in selected}
    for s in reversed(plan):        # plan order: a step comes after everything it needs
        if s.name in wanted:
            wanted.update(s.needs)
    return [s for s in plan if s.name in wanted]


def select(plan: list[Step], only) -> list[Step]:
    """The steps named by `only` (step or group names); all of them without it."""
    if not only:
        return list(plan)
    wanted = set(only)
    return [s for s in plan if s.name in wanted or wanted & set(s.groups)]
