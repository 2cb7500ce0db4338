"""`fawam reproduce`: the plan runs every variant on one budget, a tiny reproduction runs end to end
and writes its report, a rerun retrains nothing, the claims follow their written rule, and bad
options are refused before anything runs."""

import dataclasses
import json
import shutil
import subprocess
import sys

import pytest

import fawam.presets as presets
from fawam.cli import build_parser, main, options
from fawam.eval.config import EvalCommand, config_id, episode_config, resolve_policy, runtime_config
from fawam.presets import EVAL_FIRST_SEED, PRESET_NAMES, TRAIN_PRESETS
from fawam.reproduce import claims, figures
from fawam.reproduce.command import ReproduceCommand, run_steps
from fawam.reproduce.ledger import Ledger
from fawam.reproduce.plan import MAIN_ROWS, TAU_SWEEP, budget, build_plan, select, tau_row
from fawam.reproduce.results import Row, row_result
from fawam.reproduce.steps import (Context, done, eval_command, execute, lockstep_partners, train_argv,
                                   train_command, train_overrides)
from fawam.train.command import TrainCommand

TASK = "wipe_vase"          # a tau-sweep task, so that one task exercises every table
VARIANTS = ("action", "obs_only", "ge_act", "vla_none", "vla_forcevla", "vla_tavla")


def _plan(**kw):
    cmd = ReproduceCommand(**{"preset": "tiny", "trials": 3, "perturb_trials": 2, **kw})
    return cmd, {s.name: s for s in build_plan(cmd)}


# ---- the plan ------------------------------------------------------------------------------------

@pytest.mark.parametrize("preset", PRESET_NAMES)
def test_every_variant_trains_with_the_action_stages_steps_x_batch(preset):
    cmd, plan = _plan(preset=preset)
    action = TRAIN_PRESETS[preset].action
    assert {plan[v].units for v in VARIANTS} == {action.steps * action.batch_size}
    ctx = Context(cmd, ("erase_whiteboard", "peel_cucumber", "pivot_box", "wipe_vase"))
    for v in VARIANTS:          # one demonstration store and the preset's budget for all of them
        c = train_command(plan[v], ctx)
        assert c.preset == preset and c.data == str(ctx.paths["demos"]) and c.tasks is None


def test_a_preset_whose_baselines_would_train_less_is_refused(monkeypatch):
    tiny = TRAIN_PRESETS["tiny"]
    monkeypatch.setitem(TRAIN_PRESETS, "tiny", dataclasses.replace(tiny, vla=dataclasses.replace(tiny.vla, steps=10)))
    with pytest.raises(ValueError, match="same steps x batch"):
        _plan()


def test_the_plan_maps_every_row_to_its_command():
    cmd, plan = _plan()
    ctx = Context(cmd, ("peel_cucumber", "wipe_vase"))
    ge, obs = train_command(plan["ge_act"], ctx), train_command(plan["obs_only"], ctx)
    assert (ge.use_force_obs, ge.predict_wrench, ge.run_name) == (False, False, "ge_act")
    assert (obs.use_force_obs, obs.predict_wrench, obs.run_name) == (True, False, "obs_only")
    assert [train_command(plan[f"vla_{f}"], ctx).vla_force for f in ("none", "forcevla", "tavla")] == \
        ["none", "forcevla", "tavla"]
    full, ro = train_command(plan["residual"], ctx), train_command(plan["residual_res_only"], ctx)
    assert full.variant == "full" and full.force_encoder.endswith("runs/action/final")
    assert full.intervention_data[0].endswith("interventions_action")
    assert ro.variant == "res_only" and ro.force_encoder == "fresh" and ro.intervention_data[0].endswith(
        "interventions_ge_act")
    assert plan["interventions_ge_act"].spec == "ge_act" and plan["interventions"].spec == "action"
    ev = {n: eval_command(s, ctx) for n, s in plan.items() if s.kind == "eval"}
    for row, _, policy, corrector in MAIN_ROWS:
        assert ev[f"eval_{row}"].policy.endswith(f"runs/{policy}/final") and ev[f"eval_{row}_latency"].latency_aware
        assert (ev[f"eval_{row}"].corrector is None) == (corrector is None)
    assert ev["eval_res_only"].policy.endswith("runs/ge_act/final") and \
        ev["eval_res_only"].corrector.endswith("runs/residual_res_only/final")
    hz = ev["eval_fawam_perturb_hz120"]
    assert hz.perturbation and hz.corrector_hz == 120 and hz.trials == 2 and ev["eval_fawam_perturb"].corrector_hz == 10
    assert [ev[f"eval_{tau_row(t)}"].tau for t in TAU_SWEEP] == list(TAU_SWEEP)
    assert ev["eval_fawam_tau0"].task_list == ("peel_cucumber", "wipe_vase") and ev["eval_fawam"].trials == 3
    assert {s.policy for s in ev.values() if s.policy.startswith("scripted:")} == \
        {"scripted:privileged", "scripted:noisy", "scripted:noisy_force"}


def test_the_world_model_rows_are_measured_before_the_vla_baselines_train():
    _, plan = _plan(train_seeds=2, force_entry_rows=True)
    names = list(plan)
    assert all(names.index(n) < names.index(s.name) for s in plan.values() for n in s.needs)
    for k in ("", "_seed1"):
        first_vla = names.index(f"vla_none{k}")
        assert names.index(f"eval_fawam{k}") < first_vla and names.index(f"eval_res_only{k}") < first_vla
        assert names.index(f"eval_fawam_base_both{k}") < first_vla < names.index(f"eval_pi05{k}")
        # each VLA's rows right after its training, before the next VLA trains
        assert names.index(f"eval_pi05_latency{k}") < names.index(f"vla_forcevla{k}") < \
            names.index(f"eval_forcevla{k}") < names.index(f"vla_tavla{k}") < names.index(f"eval_tavla{k}")
    assert names.index("eval_tavla_latency") < names.index("ae_seed1")      # seed 0 whole, first


def test_train_seeds_repeat_every_learned_step_under_its_own_root_and_seed():
    cmd, plan = _plan(train_seeds=3, out="/r")
    ctx = Context(cmd, (TASK,))
    learned = [n for n, s in plan.items() if s.seed == 0 and (s.kind in ("train", "interventions") or
                                                               (s.kind == "eval" and s.needs))]
    for k in (1, 2):
        assert {n for n, s in plan.items() if s.seed == k} == {f"{n}_seed{k}" for n in learned}
    assert "eval_scripted_privileged_seed1" not in plan and "collect_seed1" not in plan and "trace_seed1" not in plan
    names = list(plan)
    assert all(names.index(n) < names.index(f"{n}_seed1") < names.index(f"{n}_seed2") for n in learned)
    res = plan["residual_seed2"]
    assert res.needs == ("interventions_seed2", "action_seed2") and res.row == "residual"
    tc = train_command(res, ctx)
    assert tc.out == "/r/seed2/runs" and tc.force_encoder == "/r/seed2/runs/action/final"
    assert tc.intervention_data == ("/r/seed2/data/interventions_action",) and tc.data == "/r/data/demos_noisy_force"
    assert train_overrides(res, ctx) == {"seed": 2} and train_overrides(plan["residual"], ctx) == {}
    assert train_overrides(plan["video_seed1"], ctx) == {"seed": budget("tiny", "video")["seed"] + 1}
    ev = eval_command(plan["eval_fawam_seed1"], ctx)
    assert ev.policy == "/r/seed1/runs/action/final" and ev.corrector == "/r/seed1/runs/residual/final"
    assert ev.out == "/r/seed1/eval/fawam"
    assert {s.name for s in select(list(plan.values()), ("seed2",))} == {f"{n}_seed2" for n in learned}
    assert [s.name for s in lockstep_partners(plan["action_seed1"], list(plan.values()), ctx)] == \
        ["obs_only_seed1", "ge_act_seed1"]


def test_force_entry_rows_add_two_decoder_variants_trained_in_stage_2s_lockstep():
    _, plain = _plan()
    assert not [n for n in plain if "token" in n or "both" in n]
    cmd, plan = _plan(force_entry_rows=True, train_seeds=2, tasks=(TASK,), threads=1)
    ctx = Context(cmd, (TASK,))
    for run, entry in (("action_token", "token"), ("action_both", "both")):
        tc = train_command(plan[run], ctx)
        assert (tc.stage, tc.force_entry, tc.run_name) == ("action", entry, run)
        assert options(TrainCommand, build_parser().parse_args(["train", *train_argv(tc)])) == tc
        assert eval_command(plan[f"eval_fawam_base_{entry}"], ctx).policy.endswith(f"runs/{run}/final")
        assert eval_command(plan[f"eval_fawam_base_{entry}"], ctx).corrector is None
        assert f"{run}_seed1" in plan and f"eval_fawam_base_{entry}_seed1" in plan
    assert [s.name for s in lockstep_partners(plan["action"], list(plan.values()), ctx)] == \
        ["obs_only", "ge_act", "action_token", "action_both"]


def test_a_training_seed_reaches_the_trainer_and_a_run_of_another_seed_is_not_done(tmp_path):
    from synthetic_store import write_synthetic_store

    cmd, plan = _plan(train_seeds=2, out=str(tmp_path), tasks=(TASK,), threads=1, progress=False)
    ctx = Context(cmd, (TASK,))
    write_synthetic_store(ctx.paths["demos"], tasks=(TASK,), seeds=(0, 1, 9), frames=24)
    step = plan["ae_seed1"]
    assert not done(step, ctx)
    execute(step, ctx)
    cfg = json.loads((tmp_path / "seed1" / "runs" / "ae" / "final" / "config.json").read_text())
    assert cfg["train"]["seed"] == budget("tiny", "ae")["seed"] + 1 and done(step, ctx)
    (tmp_path / "runs").mkdir()            # the same run where seed 0's belongs: not seed 0's run
    (tmp_path / "seed1" / "runs" / "ae").rename(tmp_path / "runs" / "ae")
    assert not done(plan["ae"], ctx)


def test_rows_pool_their_training_seeds_and_a_claim_needs_every_seed_to_agree(tmp_path):
    from fawam.reproduce.results import merge_seeds

    a = merge_seeds({0: _rows(a=_info(18, 20))["a"], 1: _rows(a=_info(17, 20))["a"], 2: _rows(a=_info(19, 20))["a"]})
    assert (a.overall["successes"], a.overall["episodes"]) == (54, 60) and a.complete and not a.note
    assert [s["successes"] for s in a.by_seed.values()] == [18, 17, 19]
    b = merge_seeds({0: _rows(b=_info(6, 20))["b"], 1: _rows(b=_info(5, 20))["b"], 2: _rows(b=_info(9, 20))["b"]})
    rows = {"fawam": a, "res_only": b}
    v = {x.key: x for x in claims.evaluate_claims(rows)}["res_lt_full"]
    assert v.verdict == claims.HOLDS and "per training seed 90 vs 30, 85 vs 25, 95 vs 45" in v.ours
    # the pooled intervals still separate, but one training seed reverses the order
    b2 = merge_seeds({0: _rows(b=_info(6, 20))["b"], 1: _rows(b=_info(18, 20))["b"], 2: _rows(b=_info(2, 20))["b"]})
    v = {x.key: x for x in claims.evaluate_claims({"fawam": a, "res_only": b2})}["res_lt_full"]
    assert v.verdict == claims.NOISE and "not above in every seed" in v.ours
    # the figure marks each seed: the pooled row draws otherwise than one seed of the same 54/60
    one = {"fawam": _rows(a=_info(54, 60))["a"]}
    assert figures.success_bars(rows, ["fawam"], tmp_path / "seeds.png", "t").read_bytes() != \
        figures.success_bars(one, ["fawam"], tmp_path / "one.png", "t").read_bytes()
    partial = merge_seeds({0: _rows(a=_info(18, 20))["a"], 1: row_result("a", "a", {"episodes": []}, (TASK,), 20)})
    assert not partial.complete and "training seeds 1 not run" in partial.note
    refused = Row("a", "a", (TASK,), 20, note="not run; record not pooled: its operator differs")
    both = merge_seeds({0: _rows(a=_info(18, 20))["a"], 1: refused})
    assert "seed 1: not run; record not pooled: its operator differs" in both.note and "seeds 1 not run" not in both.note


def test_without_a_tau_task_the_sweep_is_not_planned_and_only_selects_by_group():
    _, plan = _plan(tasks=("erase_whiteboard",))
    assert not [n for n in plan if "tau" in n]
    steps = list(plan.values())
    assert {s.name for s in select(steps, ("latency",))} == {f"eval_{r}_latency" for r, *_ in MAIN_ROWS}
    assert {s.name for s in select(steps, ("ablation",))} >= {"eval_ge_act", "eval_obs_only", "eval_fawam_base",
                                                             "eval_res_only", "eval_fawam", "residual_res_only"}


def test_a_training_command_passes_through_the_cli_unchanged():
    cmd, plan = _plan(tasks=(TASK,), threads=1)
    parser = build_parser()
    for name in ("ge_act", "obs_only", "vla_tavla", "residual_res_only"):
        c = train_command(plan[name], Context(cmd, (TASK,)))
        assert options(TrainCommand, parser.parse_args(["train", *train_argv(c)])) == c


# ---- options -----------------------------------------------------------------------------------

@pytest.mark.parametrize("argv, message", [(["--only", "stage9"], "unknown step or group"),
                                           (["--trials", "0"], "--trials must be >= 1"),
                                           (["--perturb-trials", "0"], "--perturb-trials must be >= 1")])
def test_bad_options_are_usage_errors_before_anything_runs(tmp_path, capsys, argv, message):
    assert main(["reproduce", "--preset", "tiny", "--out", str(tmp_path / "r"), *argv]) == 2
    assert message in capsys.readouterr().err and not (tmp_path / "r").exists()


@pytest.mark.parametrize("argv", [["--help"], ["reproduce", "--help"]])
def test_help_does_not_import_torch(argv):
    code = (f"import sys\nfrom fawam.cli import main\ntry:\n    main({argv!r})\nexcept SystemExit:\n"
            "    pass\nassert 'torch' not in sys.modules, 'torch imported'")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0 and "usage: fawam" in done.stdout, done.stderr


def test_corrector_hz_reaches_the_runtime_and_the_episode_config_id():
    base = EvalCommand(policy="scripted:noisy")
    fast = dataclasses.replace(base, corrector_hz=120.0)
    scripted = resolve_policy(base)
    assert runtime_config(fast, scripted).corrector_hz == 120.0 and runtime_config(base, scripted).corrector_hz == 10
    assert config_id(episode_config(base, scripted)) != config_id(episode_config(fast, scripted))
    parsed = options(EvalCommand, build_parser().parse_args(["eval", "--policy", "scripted:noisy", "--corrector-hz",
                                                             "120"]))
    assert parsed == fast
    with pytest.raises(ValueError, match="7.0 Hz"):
        dataclasses.replace(base, corrector_hz=7.0).validate()      # not a whole number of 120 Hz ticks


# ---- the claims rule ---------------------------------------------------------------------------

def _info(successes: int, n: int, task: str = TASK, times=None) -> dict:
    """A synthetic eval_info.json: `successes` of n trials of one task succeed (in `times` s)."""
    times = times or [20.0] * successes
    eps = [{"task": task, "trial": i, "success": i < successes, "failure_reason": None if i < successes else "jammed",
            "time_to_success_s": times[i] if i < successes else None, "chunk_latency_s": {"median": 0.01}}
           for i in range(n)]
    return {"config_id": "x", "episodes": eps}


def _rows(**infos) -> dict:
    return {k: row_result(k, k, v, (TASK,), len(v["episodes"])) for k, v in infos.items()}


def test_a_difference_holds_only_when_the_wilson_intervals_separate():
    assert claims.beats(_rows(a=_info(19, 20))["a"].overall, _rows(b=_info(5, 20))["b"].overall) == claims.HOLDS
    assert claims.beats(_rows(a=_info(5, 20))["a"].overall, _rows(b=_info(19, 20))["b"].overall) == claims.FAILS
    one_episode = claims.beats(_rows(a=_info(15, 20))["a"].overall, _rows(b=_info(14, 20))["b"].overall)
    assert one_episode == claims.NOISE
    verdicts = {v.key: v for v in claims.evaluate_claims(_rows(fawam=_info(18, 20), res_only=_info(6, 20),
                                                               obs_only=_info(12, 20), fawam_base=_info(11, 20)))}
    assert verdicts["res_lt_full"].verdict == claims.HOLDS
    assert verdicts["obs_lt_obs_pre"].verdict == claims.NOISE and "-5.0 points" in verdicts["obs_lt_obs_pre"].ours
    assert verdicts["force_beats_vision"].verdict == claims.NOT_RUN     # no VLA row in these rows
    assert verdicts["full_best"].verdict == claims.NOISE                 # 18/20 against 12/20 overlaps


def test_tau_and_time_claims_follow_their_rules():
    sweep = {tau_row(t): _info(k, 20) for t, k in zip(TAU_SWEEP, (4, 10, 15, 18, 14))}
    assert claims.tau_near_best(_rows(**sweep), (TASK,)).verdict == claims.HOLDS
    sweep[tau_row(0.2)] = _info(20, 20)
    sweep[tau_row(0.8)] = _info(8, 20)
    assert claims.tau_near_best(_rows(**sweep), (TASK,)).verdict == claims.FAILS
    flat = {tau_row(t): _info(10, 20) for t in TAU_SWEEP}
    assert claims.tau_near_best(_rows(**flat), (TASK,)).verdict == claims.NOISE
    fast, slow = _info(10, 10, times=[20.0 + i % 3 for i in range(10)]), _info(10, 10, times=[40.0 + i % 3 for i in range(10)])
    assert claims.faster(*_rows(a=fast, b=slow).values())[0] == claims.HOLDS
    assert claims.faster(*_rows(a=slow, b=fast).values())[0] == claims.FAILS
    near = _info(10, 10, times=[20.5 + i % 3 for i in range(10)])
    assert claims.faster(*_rows(a=fast, b=near).values())[0] == claims.NOISE
    assert claims.faster(*_rows(a=_info(1, 10), b=slow).values())[0] == claims.NOT_RUN   # one success: no variance


# ---- the runner: outcomes in the ledger ----------------------------------------------------------

def test_a_failed_step_blocks_its_dependants_and_not_the_others(tmp_path, monkeypatch):
    import fawam.reproduce.steps as steps

    cmd, plan = _plan(tasks=(TASK,), out=str(tmp_path))
    state = {}

    def execute(step, ctx):
        if step.name == "interventions":
            raise RuntimeError("the operator could not run")
        state[step.name] = True
        # resumed trainings: the processes before this one trained 600 s (a VLA), 90 s (the group)
        return {"train_seconds_before": {"vla_none": 600.0, "action": 90.0}.get(step.name, 0.0)}

    monkeypatch.setattr(steps, "done", lambda step, ctx: state.get(step.name, False))
    monkeypatch.setattr(steps, "execute", execute)
    groups = []
    monkeypatch.setattr(steps, "train_together", lambda group, ctx: groups.append([s.name for s in group]) or
                        [execute(s, ctx) for s in group])
    ledger = Ledger(tmp_path / "stages.json")
    out = run_steps(list(plan.values()), list(plan.values()), Context(cmd, (TASK,)), ledger)
    assert groups == [["action", "obs_only", "ge_act"]]     # stage 2's variants, in lockstep
    assert out["interventions"] == "failed" and out["residual"] == "blocked" and out["eval_fawam"] == "blocked"
    assert out["interventions_ge_act"] == out["residual_res_only"] == out["eval_res_only"] == "done"
    assert out["eval_fawam_base"] == "done"
    saved = json.loads((tmp_path / "stages.json").read_text())["stages"]
    assert saved["interventions"]["error"] == "RuntimeError: the operator could not run"
    assert saved["residual"]["needs"] == ["interventions"] and saved["action"]["wall_s"] >= 0
    assert saved["ge_act"]["wall_s"] == saved["action"]["wall_s"] and "group_wall_s" in saved["ge_act"]["detail"]
    assert saved["vla_none"]["wall_s"] >= 600 and saved["action"]["wall_s"] >= 30     # 90 s shared by three
    assert saved["vla_forcevla"]["wall_s"] < 30


# ---- end to end on the tiny preset -------------------------------------------------------------

@pytest.fixture
def tiny_chunks_of_one_second(monkeypatch):
    """The tiny preset with 30-step chunks, so that the untrained tiny policy runs 1 s open loop
    per chunk and the operator finds something to correct on the one task here: with tiny's
    8-step chunks (the loop replans every 0.27 s) it may correct nothing, and stage 3 refuses an
    intervention store without a corrected frame."""
    windows = presets.WINDOW_PRESETS["tiny"]
    monkeypatch.setitem(presets.WINDOW_PRESETS, "tiny", dataclasses.replace(windows, chunk_len=30))
    tiny = presets.MODEL_PRESETS["tiny"]

    def model():
        m = tiny()
        m.action = dataclasses.replace(m.action, chunk_len=30)
        return m

    monkeypatch.setitem(presets.MODEL_PRESETS, "tiny", model)


SECTIONS = ("## Main results (paper Table 1)", "## Ablations (paper Table 2)", "## Perturbations (paper Table 3)",
            "## Gate threshold tau", "## Latency-aware against ideal", "## Claims", "## Execution time",
            "## Failure reasons", "## Figures", "## Decisions", "## Stages (wall time", "## Config, seeds")
FIGURES = ("success_main.png", "success_ablation.png", "execution_time.png", "tau.png", "wrench_trace.png",
           "failures.png")


def test_a_checkpoint_counts_as_trained_on_this_store_through_a_link_and_not_on_another(tmp_path):
    cmd, plan = _plan(out=str(tmp_path / "r"), tasks=(TASK,))
    ctx = Context(cmd, (TASK,))
    store = tmp_path / "store"
    store.mkdir()
    ctx.paths["demos"].parent.mkdir(parents=True)
    ctx.paths["demos"].symlink_to(store)          # data/demos_<mode> linked to a store collected elsewhere
    b = budget("tiny", "ae")
    final = ctx.final("ae")
    final.mkdir(parents=True)

    def trained_on(root):
        (final / "config.json").write_text(json.dumps({
            "stage": "ae", "step": b["steps"], "train": {"steps": b["steps"], "batch_size": b["batch_size"]},
            "data": {"root": str(root), "tasks": [TASK]}}))
        return done(plan["ae"], ctx)

    assert trained_on(store) and trained_on(ctx.paths["demos"])
    assert not trained_on(tmp_path / "another_store")


def test_a_step_rerun_on_finished_work_keeps_the_time_of_the_work(tmp_path):
    _, plan = _plan(out=str(tmp_path / "r"), tasks=(TASK,))
    ledger = Ledger(tmp_path / "stages.json")
    ledger.done("eval_fawam", plan["eval_fawam"], 60.0, {"episodes": 2, "episodes_run": 2})
    ledger.done("eval_fawam", plan["eval_fawam"], 0.1, {"episodes": 2, "episodes_run": 0})   # all there already
    assert ledger.stages["eval_fawam"]["wall_s"] == 60.0 and "no episode ran" in ledger.stages["eval_fawam"]["detail"]["note"]
    ledger.done("eval_fawam", plan["eval_fawam"], 30.0, {"episodes": 3, "episodes_run": 1})   # one more trial
    assert ledger.stages["eval_fawam"]["wall_s"] == 30.0
    ledger.done("ae", plan["ae"], 5.0, {})                            # a training step: this invocation's time
    assert ledger.stages["ae"]["wall_s"] == 5.0 and "note" not in ledger.stages["ae"]["detail"]
    ledger.checked("video", plan["video"])                            # complete, not run by this ledger: untimed
    assert ledger.stages["video"]["wall_s"] is None and "not run by this ledger" in ledger.stages["video"]["detail"]["note"]


def test_the_stage_table_shows_a_step_blocked_earlier_whose_needs_have_finished_as_pending(tmp_path):
    from fawam.reproduce.report import _stages_table

    _, plan = _plan(out=str(tmp_path / "r"), tasks=(TASK,))
    ledger = Ledger(tmp_path / "stages.json")
    ledger.record("vla_none", status="blocked", needs=["ae"], wall_s=None)      # the first invocation
    ledger.record("eval_pi05", status="blocked", needs=["vla_none"], wall_s=None)

    def table():
        lines = _stages_table(list(plan.values()), ledger).splitlines()
        return {line.split(" | ")[0].strip("| "): line for line in lines}

    rows = table()
    assert "| blocked |" in rows["vla_none"] and "needs ae" in rows["vla_none"]
    ledger.done("ae", plan["ae"], 5.0, {})                              # ae finished in a later one
    rows = table()
    assert "| pending |" in rows["vla_none"] and "was blocked on ae" in rows["vla_none"]
    assert "| blocked |" in rows["eval_pi05"]                           # vla_none has not finished


def test_tiny_reproduction_runs_every_step_writes_the_report_and_a_rerun_retrains_nothing(
        tmp_path, tiny_chunks_of_one_second, capsys):
    out = tmp_path / "r"
    # On suite v0: the untrained tiny policies fail, and on the v1 arm they fail slowly (60 s
    # episodes, 24 evaluations); the pipeline is one code path for both suites (the v1 smoke test
    # below runs a v1 step through it).
    argv = ["reproduce", "--preset", "tiny", "--tasks", TASK, "--trials", "1", "--perturb-trials", "1", "--out",
            str(out), "--threads", "1", "--no-progress", "--suite-version", "v0"]
    assert main(argv) == 0
    ledger = json.loads((out / "stages.json").read_text())["stages"]
    assert len(ledger) == 38 and {e["status"] for e in ledger.values()} == {"done"}
    report = (out / "report.md").read_text()
    for section in SECTIONS:
        assert section in report
    assert "not run" not in report.split("## Main results")[1].split("## Claims")[0]     # every table row ran
    for name in FIGURES:
        assert (out / "figures" / name).stat().st_size > 0 and f"](figures/{name})" in report
    # every variant's checkpoint holds the same steps x batch on the same data
    finals = {v: json.loads((out / "runs" / v / "final" / "config.json").read_text()) for v in VARIANTS}
    assert {(c["train"]["steps"], c["train"]["batch_size"], c["data"]["root"]) for c in finals.values()} == \
        {(30, 8, str(out / "data" / "demos_noisy_force"))}
    hz = json.loads((out / "eval" / "fawam_perturb_hz120" / "eval_info.json").read_text())
    assert hz["config"]["runtime"]["corrector_hz"] == 120.0 and hz["config"]["perturbation"]
    assert hz["episodes"][0]["seed"] == EVAL_FIRST_SEED
    trace = json.loads((out / "trace" / "trace.json").read_text())
    assert trace["task"] == TASK and trace["record"]["corrector_calls"] > 0

    artifacts = sorted(out.glob("runs/*/final/model.safetensors")) + sorted(out.glob("eval/*/eval_info.json"))
    assert len(artifacts) == 10 + 24
    mtimes = {p: p.stat().st_mtime_ns for p in artifacts}
    capsys.readouterr()
    assert main(argv) == 0
    log = capsys.readouterr().err
    assert log.count("complete, skipped") == 38 and " done in " not in log
    assert {p: p.stat().st_mtime_ns for p in artifacts} == mtimes
    again = json.loads((out / "stages.json").read_text())["stages"]
    assert {k: e["wall_s"] for k, e in again.items()} == {k: e["wall_s"] for k, e in ledger.items()}

    # The records that outlive the machine: one small JSON per step, written as each finished.
    records = out / "records"
    assert len(list(records.glob("*.json"))) == 38 and (records / "trace" / "trace.npz").is_file()
    fawam = json.loads((records / "eval_fawam.json").read_text())
    assert fawam["key"]["suite_version"] == "v0" and fawam["key"]["preset"] == "tiny" and fawam["key"]["demos_id"]
    assert set(fawam["checkpoint_ids"]["policy"]) == {"autoencoder", "video", "action"}
    assert fawam["runs"] == {"policy": "action", "corrector": "residual"} and len(fawam["episodes"]) == 1
    assert sum(p.stat().st_size for p in records.glob("*.json")) < 200_000          # compact: no videos, no weights

    # Another machine with the records alone, one row's record lost: only what that row rests on
    # is rebuilt (the others' trainings are not run), bit for bit, and the report pools the rest.
    book = tmp_path / "book"
    shutil.copytree(records, book)
    (book / "eval_fawam.json").unlink()
    out2 = tmp_path / "r2"
    argv2 = [*argv[:argv.index("--out")], "--out", str(out2), *argv[argv.index("--out") + 2:], "--records", str(book)]
    capsys.readouterr()
    assert main(argv2) == 0
    log = capsys.readouterr().err
    ran = {line.split("] ", 1)[1].split(":")[0] for line in log.splitlines() if ": done in " in line}
    assert ran == {"collect", "ae", "video", "action", "interventions", "residual", "eval_fawam"}
    assert log.count("recorded, skipped") == 38 - len(ran)
    rebuilt = json.loads((out2 / "runs" / "action" / "final" / "config.json").read_text())["modules"]
    assert rebuilt == finals["action"]["modules"]                                     # bit for bit
    report2 = (out2 / "report.md").read_text()
    assert "not pooled" not in report2 and "not run" not in report2.split("## Main results")[1].split("## Claims")[0]
    assert "from the records" in report2 and "| recorded |" in report2
    # a record of another recipe is not pooled, and the report says why
    pi05 = json.loads((book / "eval_pi05.json").read_text())
    (book / "eval_pi05.json").write_text(json.dumps({**pi05, "key": {**pi05["key"], "recipe_id": "0" * 16}}))
    assert main([*argv2, "--report-only"]) == 0
    assert "record not pooled: its recipe differs" in (out2 / "report.md").read_text()


def test_report_only_on_a_partial_run_says_not_run(tmp_path):
    out = tmp_path / "r"
    base = ["reproduce", "--preset", "tiny", "--tasks", TASK, "--trials", "1", "--out", str(out), "--no-progress",
            "--suite-version", "v0"]
    assert main([*base, "--only", "eval_scripted_privileged"]) == 0
    assert main([*base, "--report-only"]) == 0
    report = (out / "report.md").read_text()
    main_table = report.split("## Main results")[1].split("Reference rows")[0]
    assert main_table.count("not run") >= 6 and "| scripted:privileged | 1/1 |" in report
    assert "| eval_fawam | not run |" in report and "| eval_scripted_privileged | done |" in report
    claims_table = report.split("## Claims")[1].split("Rule")[0]
    assert claims_table.count("**not run**") == 7
    results = json.loads((out / "results.json").read_text())           # the same rows as data
    done = results["rows"]["scripted_privileged"]
    assert done["ran"] and done["overall"]["episodes"] == 1 and set(done["per_task"]) == {TASK}
    assert not results["rows"]["fawam"]["ran"] and results["rows"]["fawam"]["note"].startswith("not run")
    assert [c["verdict"] for c in results["claims"]] == ["not run"] * 7 and results["command"]["preset"] == "tiny"
    # an eval_info.json of another config (say, older checkpoints) is no row of this run; its record,
    # written when the row ran with this run's config, still is
    info_path = out / "eval" / "scripted_privileged" / "eval_info.json"
    info_path.write_text(json.dumps({**json.loads(info_path.read_text()), "config_id": "0123456789abcdef"}))
    assert main([*base, "--report-only"]) == 0
    assert "| scripted:privileged | 1/1 |" in (out / "report.md").read_text()
    (out / "records" / "eval_scripted_privileged.json").unlink()
    assert main([*base, "--report-only"]) == 0
    report = (out / "report.md").read_text()
    assert "| scripted:privileged | 1/1 |" not in report and "stale eval_info.json, config 0123456789abcdef" in report


def test_a_reproduction_runs_on_the_suite_it_names(tmp_path):
    out = tmp_path / "r"
    base = ["reproduce", "--preset", "tiny", "--tasks", "peel_cucumber", "--trials", "1", "--out", str(out),
            "--no-progress", "--only", "eval_scripted_noisy_force"]
    assert main(base) == 0
    info = json.loads((out / "eval" / "scripted_noisy_force" / "eval_info.json").read_text())
    assert info["config"]["suite_version"] == "v1" and "friction_scale_1" in info["episodes"][0]["hidden"]
    assert main([*base, "--suite-version", "v0", "--out", str(tmp_path / "r0")]) == 0
    info = json.loads((tmp_path / "r0" / "eval" / "scripted_noisy_force" / "eval_info.json").read_text())
    assert info["config"]["suite_version"] == "v0" and "hidden" not in info["episodes"][0]
