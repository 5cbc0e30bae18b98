"""`robossm eval`: one parser for every way of evaluating; an option of another way is refused."""
from __future__ import annotations

import pytest

from robossm_ros.cli import main


@pytest.mark.parametrize("argv, says", [
    (["eval", "--offline", "--prompt-bags", "b"], "--prompt-bags: not an option of --offline"),
    (["eval", "--over-ros", "--tasks", "a", "--preset", "p"], "--tasks, --preset: not an option of --over-ros"),
    (["eval", "--queries", "2"], "--queries: not an option of the in-process evaluation"),
    (["eval", "--over-ros", "--checkpoint", "c"], "--checkpoint and --prompt-bags are required"),
    (["eval", "--checkpoint", "c"], "--checkpoint and --bags are required"),
])
def test_options_belong_to_their_way(argv, says, capsys):
    assert main(argv) == 2
    assert says in capsys.readouterr().err


def test_over_ros_takes_one_value_of_a_shared_list_option(capsys):
    assert main(["eval", "--over-ros", "--checkpoint", "c", "--prompt-bags", "b", "--prompt-demos", "1,2"]) == 1
    assert "--over-ros takes one --prompt-demos value, got [1, 2]" in capsys.readouterr().err
