"""The command line names what is wrong instead of failing deep inside."""

import pytest

from fawam.cli import main
from fawam.presets import COLLECT_PRESETS, get_preset


def test_unknown_preset_names_the_valid_ones():
    with pytest.raises(ValueError, match="tiny.*small.*paper"):
        get_preset(COLLECT_PRESETS, "huge")


def test_cli_refuses_unknown_task_and_preset(capsys):
    with pytest.raises(SystemExit):
        main(["collect", "--task", "erase_the_moon", "--episodes", "1"])
    assert "erase_whiteboard" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["collect", "--preset", "huge"])
    assert "small" in capsys.readouterr().err


def test_tasks_lists_all_four(capsys):
    assert main(["tasks"]) == 0
    out = capsys.readouterr().out
    for name in ("erase_whiteboard", "peel_cucumber", "pivot_box", "wipe_vase"):
        assert name in out


# ---- fawam collect: options from fawam.collect.command's dataclasses --------------------------------

def _record_calls(monkeypatch, module, name):
    calls = []

    def fake(task, episodes, root, **kw):
        calls.append({"task": task, "episodes": episodes, "root": str(root), **kw})
        return {"interrupted": False, "damaged": [], "errors": {}}

    monkeypatch.setattr(module, name, fake)
    monkeypatch.setattr(module, "format_summary", lambda s: "summary")
    return calls


def test_collect_takes_a_repeated_task_and_out_as_root(monkeypatch):
    from fawam.collect import demos

    calls = _record_calls(monkeypatch, demos, "collect")
    assert main(["collect", "--task", "wipe_vase", "--task", "pivot_box", "--episodes", "4", "--out", "d",
                 "--first-seed", "7", "--workers", "3", "--mode", "noisy", "--image-width", "64",
                 "--image-height", "48", "--perturbation", "--action-noise-m", "0.004", "--suite-version", "v0"]) == 0
    assert [c["task"] for c in calls] == ["wipe_vase", "pivot_box"]
    assert calls[0] == {"task": "wipe_vase", "episodes": 4, "root": "d", "workers": 3, "first_seed": 7,
                        "mode": "noisy", "image_width": 64, "image_height": 48, "perturbation": True,
                        "progress": True, "repair": False, "action_noise_m": 0.004, "suite_version": "v0"}


def test_an_explicit_episode_count_wins_over_the_presets(monkeypatch):
    from fawam.collect import demos, interventions
    from fawam.presets import COLLECT_PRESETS

    calls = _record_calls(monkeypatch, demos, "collect")
    assert main(["collect", "--preset", "paper", "--task", "erase_whiteboard", "--episodes", "2", "--no-progress"]) == 0
    assert [(c["task"], c["episodes"], c["image_width"]) for c in calls] == [
        ("erase_whiteboard", 2, COLLECT_PRESETS["paper"].image_width)]       # the preset's image size stays
    calls = _record_calls(monkeypatch, interventions, "collect_interventions")
    assert main(["collect", "--interventions", "--preset", "small", "--task", "pivot_box", "--episodes", "3",
                 "--operator", "press", "--no-progress"]) == 0
    assert [(c["episodes"], c["operator"], c["corrector"]) for c in calls] == [(3, "press", None)]


def test_collect_interventions_reads_the_registry_for_episodes_and_seeds(monkeypatch):
    from fawam.collect import interventions
    from fawam.presets import INTERVENTION_EPISODES, INTERVENTION_FIRST_SEED, INTERVENTION_PERTURBED_EPISODES
    from fawam.suite import TASK_NAMES

    calls = _record_calls(monkeypatch, interventions, "collect_interventions")
    assert main(["collect", "--interventions", "--preset", "tiny", "--no-progress", "--repair"]) == 0
    assert [c["task"] for c in calls] == list(TASK_NAMES)
    assert {(c["episodes"], c["perturbed_episodes"], c["first_seed"], c["root"], c["policy"], c["images"],
             c["repair"], c["progress"]) for c in calls} == {
        (INTERVENTION_EPISODES["tiny"], INTERVENTION_PERTURBED_EPISODES["tiny"], INTERVENTION_FIRST_SEED,
         "data/interventions", "scripted:noisy", None, True, False)}
    calls.clear()
    assert main(["collect", "--interventions", "--task", "wipe_vase", "--episodes", "3", "--no-progress"]) == 0
    assert [(c["episodes"], c["perturbed_episodes"]) for c in calls] == [(3, 0)]    # no preset: none perturbed


def test_collect_without_preset_or_episodes_is_a_usage_error(capsys):
    assert main(["collect", "--task", "wipe_vase"]) == 2
    assert "give --preset, or --task and --episodes" in capsys.readouterr().err


@pytest.mark.parametrize("argv", [["--image-keys", "K=wrist", "K=front", "K=top"],
                                  ["--image-keys", "K=wrist", "--image-keys", "K=front", "K=top"]])
def test_import_lerobot_keeps_every_image_key_mapping_given(argv):
    from fawam.cli import build_parser

    args = build_parser().parse_args(["import-lerobot", "ds", *argv])
    assert args.image_keys == ["K=wrist", "K=front", "K=top"]
    assert build_parser().parse_args(["import-lerobot", "ds"]).image_keys is None     # default: every video
