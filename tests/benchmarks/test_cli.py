"""The benchmarks' shared command line: Hydra overrides anywhere, task names checked against conf/task/."""

from __future__ import annotations

import pytest

from benchmarks.cli import BenchmarkParser, split_overrides


def _parser() -> BenchmarkParser:
    parser = BenchmarkParser("a benchmark")
    parser.add_tasks()
    parser.add_seeds([0, 1, 2])
    parser.add_device()
    return parser


def test_overrides_after_tasks_go_to_the_config_not_to_the_task_list():
    args = _parser().parse_args(["--tasks", "rope", "demo.seed=11", "policy.approach=0.25"])
    assert args.tasks == ["rope"]
    assert args.overrides == ["demo.seed=11", "policy.approach=0.25"]


def test_overrides_before_and_between_flags_keep_their_order():
    args = _parser().parse_args(["demo.seed=11", "--tasks", "wiping", "stirring", "+x=1", "--seeds", "3", "~y"])
    assert args.tasks == ["wiping", "stirring"] and args.seeds == [3] and args.device == "cpu"
    assert args.overrides == ["demo.seed=11", "+x=1", "~y"]


def test_defaults_are_every_task_and_no_overrides():
    args = _parser().parse_args([])
    assert args.tasks == ["rope", "stirring", "sweeping", "wiping"] and args.seeds == [0, 1, 2] and args.overrides == []


def test_a_flag_value_with_an_equals_sign_is_written_with_equals_and_a_bare_double_dash_is_dropped():
    assert split_overrides(["--out=a=b", "--", "trials=3", "--device", "cuda"]) == (
        ["--out=a=b", "--device", "cuda"],
        ["trials=3"],
    )


def test_an_unknown_task_is_refused_naming_the_valid_ones(capsys):
    with pytest.raises(SystemExit):
        _parser().parse_args(["--tasks", "rop", "demo.seed=11"])
    assert "'rop' is not an option of conf/task/ (valid: rope, stirring, sweeping, wiping)" in capsys.readouterr().err
