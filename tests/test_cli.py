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
