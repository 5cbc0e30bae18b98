"""One way to configure: config dataclasses whose fields carry default, help and range; the CLI derived."""
from __future__ import annotations

import argparse
import dataclasses
from dataclasses import dataclass

import pytest

from robossm_ros import config as C
from robossm_ros.cli import main
from robossm_ros.eval.config import EvalConfig, OfflineConfig
from robossm_ros.ros.eval_over_ros import OverRosConfig, OverRosOutput
from robossm_ros.sim.cli import DemosOutput
from robossm_ros.sim.demos import GenerateConfig, RatesConfig
from robossm_ros.train.cli import TrainCommand
from robossm_ros.train.config import TrainConfig

CONFIGS = (TrainConfig, TrainCommand, GenerateConfig, RatesConfig, DemosOutput, EvalConfig, OfflineConfig,
           OverRosConfig, OverRosOutput)
# the fields no instance can be made without
REQUIRED = {GenerateConfig: {"suite": "libero_object"}, RatesConfig: {"suite": "libero_object"},
            OverRosConfig: {"checkpoint": "c", "prompt_bags": ["b"]}}


def _help(capsys, argv: list[str]) -> str:
    with pytest.raises(SystemExit) as exc:
        main([*argv, "--help"])
    assert exc.value.code == 0
    return " ".join(capsys.readouterr().out.split())  # argparse wraps lines: compare on single spaces


@pytest.mark.parametrize("argv, cls, name, value, shown", [
    (["train"], TrainConfig, "epochs", 77,
     "--epochs EPOCHS passes over the training queries (paper: 200) (default: 77)"),
    (["train"], TrainConfig, "device", "cuda:3", "(default: cuda:3)"),
    (["eval"], OfflineConfig, "queries", 9, "held-out query demonstrations per task (default: 9)"),
    (["eval"], OverRosConfig, "episodes", 5, "--over-ros: K: episodes to run, from K consecutive LIBERO init "
                                            "states from --init-state (default: 5)"),
    (["eval"], EvalConfig, "workers", 3, "--workers WORKERS simulator processes (default: 3)"),
    (["demos", "generate"], GenerateConfig, "per_task", 12, "(existing bags count) (default: 12)"),
])
def test_help_shows_the_dataclass_default(capsys, monkeypatch, argv, cls, name, value, shown):
    assert shown not in _help(capsys, argv)
    monkeypatch.setattr(cls.__dataclass_fields__[name], "default", value)
    assert shown in _help(capsys, argv)  # read from the field, which the generated __init__ takes its default from


def _outside(rng: C.Range):
    """A value just outside ``rng``."""
    if rng.lo is not None:
        return rng.lo if rng.lo_open else rng.lo - 1
    return rng.hi + 1


RANGED = [(cls, o) for cls in CONFIGS for o in C.options(cls) if o.field.metadata["range"] is not None]


@pytest.mark.parametrize("cls, opt", RANGED, ids=[f"{c.__name__}.{o.name}" for c, o in RANGED])
def test_every_range_is_checked(cls, opt):
    bad = _outside(opt.field.metadata["range"])
    value = [bad] if opt.many else bad
    with pytest.raises(C.FieldError, match=rf"^{opt.name}=") as exc:
        cls(**REQUIRED.get(cls, {}), **{opt.name: value})
    assert exc.value.field == opt.name
    with pytest.raises(ValueError, match=rf"^{opt.flag} "):  # the CLI names the option
        C.build(cls, REQUIRED.get(cls, {}) | {opt.name: value})


@pytest.mark.parametrize("argv, code, line", [
    (["train", "--bags", "b", "--keypoints", "999"], 2, "robossm train: --keypoints 999: expected a value in [0, 256]"),
    (["train", "--bags", "b", "--epochs", "0"], 2, "robossm train: --epochs 0: expected a value >= 1"),
    (["demos", "generate", "--suite", "libero_object", "--per-task", "0"], 2,
     "robossm demos generate: --per-task 0: expected a value >= 1"),
    (["demos", "rates", "--suite", "libero_object", "--init-states", "51"], 2,
     "robossm demos rates: --init-states 51: expected a value in [1, 50]"),
    (["eval", "--workers", "0"], 1, "robossm eval: --workers 0: expected a value >= 1"),
    (["eval", "--gamma", "0.5,1.5"], 1, "robossm eval: --gamma 0.5,1.5: expected a value in (0, 1]"),
    (["eval", "--offline", "--queries", "0"], 1, "robossm eval --offline: --queries 0: expected a value >= 1"),
    (["eval", "--over-ros", "--checkpoint", "c", "--prompt-bags", "b", "--episodes", "0"], 1,
     "error: --episodes 0: expected a value >= 1"),
    (["eval", "--over-ros", "--checkpoint", "c", "--prompt-bags", "b", "--gamma", "1.5"], 1,
     "error: --gamma 1.5: expected a value in [0, 1]"),
])
def test_an_out_of_range_option_is_one_line_naming_it(capsys, argv, code, line):
    assert main(argv) == code
    assert capsys.readouterr().err == line + "\n"


@pytest.mark.parametrize("cls", CONFIGS, ids=lambda c: c.__name__)
def test_every_field_is_an_option_with_help(cls):
    opts = C.options(cls)  # raises for a field made without option(help=...) or of a type with no CLI form
    assert [o.name for o in opts] == [f.name for f in dataclasses.fields(cls)]
    assert all(o.field.metadata["help"] for o in opts)
    defaults = C.build(cls, REQUIRED.get(cls, {}))  # the defaults pass the checks
    parser = argparse.ArgumentParser()
    C.add_options(parser, cls)
    argv = [a for o in opts if o.required for a in (o.flag, *map(str, REQUIRED[cls][o.name]
                                                              if o.many else [REQUIRED[cls][o.name]]))]
    assert C.build(cls, parser.parse_args(argv)) == defaults


@dataclass
class _Demo:
    n: int = C.option(2, help="count", range=(1, 8))
    xs: list[int] = C.option([1, 2], sep=",", help="sizes", range=(0, None))
    names: list[str] = C.option([], repeat=True, help="names")
    pair: tuple[float, float] = C.option((0.5, 1.0), help="a pair")
    flag: bool = C.option(True, help="on or off")
    mode: str = C.option("a", choices=("a", "b"), help="which")
    path: str | None = C.option(None, help="where")

    def __post_init__(self):
        C.check_fields(self)


def test_option_shapes():
    parser = argparse.ArgumentParser()
    C.add_options(parser, _Demo)
    assert C.build(_Demo, parser.parse_args([])) == _Demo()
    args = parser.parse_args(["--n", "3", "--xs", "4,5", "--names", "a", "--names", "b", "--pair", "1", "2",
                              "--no-flag", "--mode", "b", "--path", "p"])
    assert C.build(_Demo, args) == _Demo(3, [4, 5], ["a", "b"], (1.0, 2.0), False, "b", "p")
    assert C.given(args, _Demo)["xs"] == [4, 5] and "n" not in C.given(parser.parse_args([]), _Demo)
    with pytest.raises(SystemExit):
        parser.parse_args(["--mode", "c"])  # choices: argparse's own refusal
    with pytest.raises(ValueError, match=r"^--xs 4,-1: expected a value >= 0$"):
        C.build(_Demo, parser.parse_args(["--xs", "4,-1"]))
    with pytest.raises(C.FieldError, match=r"^mode='c': expected one of a, b$"):
        _Demo(mode="c")
    assert _Demo().xs is not _Demo().xs  # a list default is copied


def test_range_text():
    assert str(C.Range(0, 64)) == "a value in [0, 64]" and 64 in C.Range(0, 64) and 65 not in C.Range(0, 64)
    assert str(C.Range(0, 1, lo_open=True)) == "a value in (0, 1]" and 0 not in C.Range(0, 1, lo_open=True)
    assert str(C.Range(1)) == "a value >= 1" and str(C.Range(hi=3)) == "a value <= 3"
