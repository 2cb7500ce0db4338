"""The records that outlive the machine (fawam.reproduce.records): what makes two records poolable,
the demonstrations' content id, and which steps a rerun still has to run."""

import json
import shutil

from fawam.collect.demos import collect
from fawam.data.store import META_DIGEST_KEY, meta_digest
from fawam.reproduce.command import ReproduceCommand, needed_steps
from fawam.reproduce.plan import build_plan
from fawam.reproduce.records import RecordBook, _eval_spec, checkpoint_conflicts, demos_id, key_difference, recipe_id

TASK = "wipe_vase"


def test_a_record_pools_only_with_the_same_suite_recipe_mode_tasks_and_demonstrations():
    ref = {"suite_version": "v1", "preset": "compact", "recipe_id": recipe_id("compact"), "mode": "noisy_force",
           "tasks": [TASK], "demos_id": "a" * 16}
    assert key_difference(dict(ref), ref) is None
    assert key_difference({**ref, "demos_id": None}, ref) is None          # not collected yet: matches any
    assert "suite differs" in key_difference({**ref, "suite_version": "v0"}, ref)
    assert "recipe differs" in key_difference({**ref, "recipe_id": recipe_id("small")}, ref)
    assert "demonstrations differs" in key_difference({**ref, "demos_id": "b" * 16}, ref)
    assert "expert mode differs" in key_difference({**ref, "mode": "privileged"}, ref)
    assert recipe_id("compact") != recipe_id("small") and recipe_id("small") == recipe_id("small")
    assert "operator (the corrector's teacher) differs" in key_difference({**ref, "operator_id": "c" * 16},
                                                                          {**ref, "operator_id": "d" * 16})


def test_a_changed_operator_refuses_only_the_rows_resting_on_its_interventions(tmp_path):
    plan = build_plan(ReproduceCommand(preset="tiny", tasks=(TASK,), trials=1, perturb_trials=1))
    by = {s.name: s for s in plan}
    key = {"suite_version": "v1", "preset": "tiny", "recipe_id": recipe_id("tiny"), "operator_id": "c" * 16,
           "mode": "noisy_force", "tasks": [TASK], "demos_id": "a" * 16}
    old, new = RecordBook(tmp_path, key, plan), RecordBook(tmp_path, {**key, "operator_id": "d" * 16}, plan)
    assert {"interventions", "residual", "eval_fawam", "eval_res_only", "eval_fawam_perturb"} <= old.operated
    assert not {"action", "eval_fawam_base", "eval_pi05", "eval_ge_act"} & old.operated
    for name in ("eval_fawam", "eval_fawam_base", "eval_pi05", "residual", "action"):
        rec = {"format": "fawam.reproduce.record/1", "step": name, "key": old.key_for(by[name])}
        if by[name].kind == "eval":
            rec.update(spec=_eval_spec(by[name]), episodes=[{}] * by[name].spec.trials)
        (tmp_path / f"{name}.json").write_text(json.dumps(rec))
    assert old.key_for(by["eval_fawam_base"])["operator_id"] is None
    assert "operator" in new.usable(by["eval_fawam"])[1] and "operator" in new.usable(by["residual"])[1]
    for name in ("action", "eval_fawam_base", "eval_pi05"):
        assert new.usable(by[name]) == (new.read(name), None)


def test_the_demonstrations_id_is_their_content_not_when_or_where_they_were_made(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    for root in (a, b):
        collect(TASK, 2, root, workers=1, progress=False, suite_version="v0")
    assert demos_id(a, [TASK]) == demos_id(b, [TASK]) is not None           # rebuilt bit for bit
    meta = b / TASK / "episode_000001" / "meta.json"
    m = json.loads(meta.read_text())
    m["created_utc"] = "1999-01-01T00:00:00Z"                                 # when: not content
    m["provenance"]["git_commit"] = "0" * 40
    meta.write_text(json.dumps({**m, META_DIGEST_KEY: meta_digest(m)}))      # sealed again: a sound episode
    assert demos_id(b, [TASK]) == demos_id(a, [TASK])
    meta.write_text(json.dumps({**m, "success": not m["success"]}))          # an edit that breaks the seal
    assert demos_id(b, [TASK]) is None
    shutil.rmtree(b / TASK / "episode_000001")
    assert demos_id(b, [TASK]) != demos_id(a, [TASK])
    assert demos_id(tmp_path / "none", [TASK]) is None


def test_records_naming_other_weights_for_one_training_are_refused():
    def ev(step, seed, policy_ids, corrector_ids=None):
        return {"step": step, "kind": "eval", "training_seed": seed, "runs": {"policy": "action", "corrector":
                "residual" if corrector_ids else None},
                "checkpoint_ids": {"policy": policy_ids, "corrector": corrector_ids}}

    a, b = {"video": "1", "action": "2"}, {"video": "1", "action": "3"}
    train = {"step": "action", "kind": "train", "training_seed": 0, "row": "action", "modules": a}
    recs = [train, ev("eval_fawam_base", 0, a), ev("eval_fawam", 0, a, {"residual": "9"}),
            ev("eval_fawam_tau0", 0, b, {"residual": "9"}), ev("eval_fawam_base_seed1", 1, b)]
    assert checkpoint_conflicts(recs) == {"eval_fawam_tau0": "its action checkpoint (seed 0) differs from the one "
                                                             "action rests on"}


def test_a_rerun_runs_only_what_the_unrecorded_rows_rest_on():
    cmd = ReproduceCommand(preset="tiny", tasks=(TASK,), trials=1, perturb_trials=1)
    plan = build_plan(cmd)
    evals = {s.name for s in plan if s.kind in ("eval", "trace")}

    def need(missing, complete=(), named=()):
        return needed_steps(plan, lambda s: s.name in complete, lambda s: s.name not in missing, set(named))

    assert need(set()) == set()                                              # every row recorded: nothing runs
    assert need({"eval_pi05"}) == {"collect", "ae", "vla_none", "eval_pi05"}
    assert need({"eval_pi05"}, complete={"collect", "ae"}) == {"vla_none", "eval_pi05"}
    assert need({"eval_fawam"}) == {"collect", "ae", "video", "action", "interventions", "residual", "eval_fawam"}
    assert need({"eval_res_only"}) >= {"ge_act", "interventions_ge_act", "residual_res_only"}
    assert "action" not in need({"eval_res_only"})
    assert need(set(), named={"vla_tavla"}) == {"collect", "ae", "vla_tavla"}   # named in --only: it runs
    assert need(evals) >= {s.name for s in plan}                              # nothing recorded: everything


def test_an_evaluation_of_a_corrector_taught_by_another_operator_is_not_complete():
    from fawam.reproduce.command import completeness

    plan = build_plan(ReproduceCommand(preset="tiny", tasks=(TASK,), trials=1, perturb_trials=1))
    by = {s.name: s for s in plan}
    # on disk: every artifact, but the corrector was taught by another operator (not complete)
    complete = completeness(plan, lambda s: s.name != "residual", {})
    assert not complete(by["eval_fawam"]) and not complete(by["eval_fawam_perturb_hz120"])
    assert complete(by["eval_fawam_base"]) and complete(by["eval_res_only"])      # not resting on it
    # its row's record names the other operator (refused): the corrector and its rows run again
    need = needed_steps(plan, complete, lambda s: s.name not in {"eval_fawam"}, set())
    assert need == {"residual", "eval_fawam"}


def test_a_selection_brings_the_steps_it_rests_on():
    from fawam.reproduce.plan import select, with_needs

    plan = build_plan(ReproduceCommand(preset="tiny", tasks=(TASK,), trials=1, perturb_trials=1, train_seeds=2))
    sel = {s.name for s in with_needs(plan, select(plan, ("seed1",)))}
    assert "collect" in sel and "ae_seed1" in sel and "ae" not in sel        # a fresh machine collects first
    assert {s.name for s in with_needs(plan, select(plan, ("eval_pi05",)))} == {"collect", "ae", "vla_none",
                                                                               "eval_pi05"}


def test_interventions_of_another_operator_are_set_aside_not_mixed(tmp_path):
    import pytest

    from fawam.collect.interventions import collect_interventions
    from fawam.reproduce.steps import _operator_id, _set_aside_other_operator

    root = tmp_path / "interventions_action"
    collect_interventions(TASK, 1, root, policy="scripted:noisy", progress=False, suite_version="v0")
    meta = root / TASK / "episode_000000" / "meta.json"
    m = json.loads(meta.read_text())
    assert m["operator_id"] == _operator_id()
    assert _set_aside_other_operator(root) is None and root.is_dir()          # this operator's: kept in place
    m["operator_id"] = "0" * 16                                              # another operator's config
    m.pop(META_DIGEST_KEY, None)
    meta.write_text(json.dumps({**m, META_DIGEST_KEY: meta_digest(m)}))
    with pytest.raises(ValueError, match="collected with"):                  # a collection does not mix them
        collect_interventions(TASK, 2, root, policy="scripted:noisy", progress=False, suite_version="v0")
    dest = _set_aside_other_operator(root)
    assert dest == tmp_path / f"interventions_action.operator-{'0' * 16}" and dest.is_dir() and not root.exists()


def test_a_corrector_taught_by_another_operator_is_set_aside_not_resumed(tmp_path):
    from fawam.reproduce.steps import _operator_id, _set_aside_other_teacher

    run = tmp_path / "residual"
    run.mkdir()
    (run / "run.json").write_text(json.dumps({"data": {"operator_ids": [_operator_id()]}}))
    assert _set_aside_other_teacher(run) is None and run.is_dir()              # this operator's: resumed
    (run / "run.json").write_text(json.dumps({"data": {"operator_ids": ["0" * 16]}}))
    dest = _set_aside_other_teacher(run)
    assert dest == tmp_path / f"residual.operator-{'0' * 16}" and (dest / "run.json").is_file() and not run.exists()
    assert _set_aside_other_teacher(tmp_path / "missing") is None               # nothing trained yet


def test_the_operators_id_changes_with_its_revision_and_the_experts_plans(monkeypatch):
    import fawam.sim as sim
    from fawam.sim import recovery

    base = recovery.operator_id("recovery")
    assert recovery.operator_id("recovery") == base and recovery.operator_id("press") != base
    with monkeypatch.context() as m:
        m.setitem(recovery.OPERATOR_REVISIONS, "recovery", recovery.OPERATOR_REVISIONS["recovery"] + 1)
        assert recovery.operator_id("recovery") != base
    with monkeypatch.context() as m:
        m.setitem(sim.EXPERT_PLANS, "pivot_box", "another plan")
        assert recovery.operator_id("recovery") != base
    assert recovery.operator_id("recovery") == base
