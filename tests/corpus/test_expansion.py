"""The adversarial corpus: inputs whose size was checked but whose expansion was not (issue 33).

A metadata.yaml of a few kB whose custom_data holds nine levels of nine YAML aliases ("billion laughs")
passed `bags inspect` and `--check` ("check: OK") while `--json` ran out of memory expanding it; seven levels
printed 294 MB. The same class elsewhere: JSON nested past any limit inside custom_data (the generation record
raised RecursionError through `bags inspect`, the checksums record failed as a "truncated or corrupt bag"
after every message was read), a results line nested too deep (RecursionError: no resume), a checkpoint
config.json nested ~900 levels (parsed, then breaks whatever walks it next), and a compressed MCAP chunk
holding far more than its header claims (a 64 kB bag took 870 MB to be refused). Each must be refused in one
line naming the file and field, within HANG_S, by every command that reads it, or absorbed keeping every record.
"""
from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import pytest

from robossm_ros.data import bag_write
from robossm_ros.data.bag_integrity import CHECKSUM_KEY
from robossm_ros.data.bag_write import GENERATION_KEY
from robossm_ros.data.cli import synthetic_episode
from tests.data.bomb_helpers import alias_bomb, lying_chunk_bag

from .conftest import TALLY, record
from .test_bad_inputs import HANG_S, SIZE, _alarm, expect_clear_error, expect_prompt_refusal, run_cli, tree_digest

DEEP_JSON = "[" * 100_000 + "]" * 100_000


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    """Bags whose metadata.yaml expands, or holds what the rosbag2 format does not allow, built once."""
    root = tmp_path_factory.mktemp("expanding_bags")
    good = bag_write.write_episode(root / "good", synthetic_episode(steps=8, image_size=SIZE, seed=3))
    meta = (good / "metadata.yaml").read_text()
    out = {"good": good}

    def variant(name: str, text: str) -> None:
        shutil.copytree(good, root / name)
        (root / name / "metadata.yaml").write_text(text)
        out[name] = root / name

    def custom(lines: str) -> str:
        return meta.replace("  custom_data:\n", "  custom_data:\n" + lines)

    variant("alias_bomb_9", custom(alias_bomb(9, "    ")))
    variant("alias_bomb_7", custom(alias_bomb(7, "    ")))
    variant("custom_data_int", custom("    robossm_ros.render_detail: 5\n"))
    variant("custom_data_list_value", custom("    robossm_ros.note: [a, b]\n"))
    variant("generation_deep", custom(f"    {GENERATION_KEY}: '{DEEP_JSON}'\n"))
    crc = re.compile(rf"    {re.escape(CHECKSUM_KEY)}: '[^']*'\n")
    variant("checksums_list", crc.sub(lambda m: f"    {CHECKSUM_KEY}: '[1, 2]'\n", meta))
    variant("checksums_deep", crc.sub(lambda m: f"    {CHECKSUM_KEY}: '{DEEP_JSON}'\n", meta))
    out["chunk_bomb"] = lying_chunk_bag(root / "chunk_bomb")  # 400 MiB of zeros its first chunk does not claim
    return out


ANCHOR = "field 'rosbag2_bagfile_information.custom_data.lol0' (line 5): YAML anchor &a0"
BAG_CASES = [  # (bag, its file the one line names, what the line must also say)
    ("alias_bomb_9", "metadata.yaml", ANCHOR),
    ("alias_bomb_7", "metadata.yaml", ANCHOR),
    ("custom_data_int", "metadata.yaml", "field 'custom_data.robossm_ros.render_detail' must be a string, got int 5"),
    ("custom_data_list_value", "metadata.yaml", "field 'custom_data.robossm_ros.note' must be a string, got list"),
    ("checksums_list", "metadata.yaml",
     f"field 'custom_data.{CHECKSUM_KEY}': expected JSON {{topic: CRC32 as 8 hex digits}}"),
    ("checksums_deep", "metadata.yaml", f"field 'custom_data.{CHECKSUM_KEY}': nested deeper than 32 levels"),
    ("chunk_bomb", "", "an MCAP chunk decompresses to more than the"),
]
SAYS = {name: (file, says) for name, file, says in BAG_CASES}
MODES = {"inspect": [], "check": ["--check"], "json": ["--json"]}


@pytest.mark.parametrize("mode", list(MODES))
@pytest.mark.parametrize("name", [c[0] for c in BAG_CASES])
def test_bags_inspect_refuses_in_one_line(bags, name, mode):
    file, says = SAYS[name]
    before = tree_digest(bags[name])
    expect_clear_error(f"bags inspect {' '.join(MODES[mode])} {name}".replace("  ", " "),
                       ["bags", "inspect", *MODES[mode], str(bags[name])], str(bags[name] / file), says)
    assert tree_digest(bags[name]) == before


def test_a_deep_generation_record_is_ignored_not_a_traceback(bags):
    """The record is informative (never needed to read the demo): unreadable, it reads as {} (was a
    RecursionError traceback from `bags inspect`)."""
    for mode in ("--check", "--json"):
        try:
            rc, out, err = run_cli(["bags", "inspect", mode, str(bags["generation_deep"])])
        except TimeoutError as exc:
            record(f"bags inspect {mode} generation_deep", "hang", str(exc))
            raise
        ok = rc == 0 and "Traceback" not in err
        if ok and mode == "--json":
            ok = json.loads(out)[0]["info"]["generation"] == {}
        record(f"bags inspect {mode} generation_deep (deep JSON in an informative record)",
               "handled" if ok else "crash", err[-500:])
        assert ok, (rc, out[-500:], err[-2000:])


def _task_dir(root: Path, bags: dict, *names: str) -> Path:
    d = root / "bags" / "some_task"
    d.mkdir(parents=True)
    for i, name in enumerate(names):
        shutil.copytree(bags[name], d / f"demo_{i:03d}")
    return d


@pytest.mark.parametrize("name", ["alias_bomb_9", "custom_data_int", "chunk_bomb"])
def test_train_and_offline_eval_refuse_naming_the_bag(bags, tiny_checkpoint, tmp_path, name):
    d = _task_dir(tmp_path, bags, "good", name)
    file, says = SAYS[name]
    bad = str(d / "demo_001" / file)
    expect_clear_error(f"train on {name}", ["train", "--bags", str(tmp_path / "bags"), "--out", str(tmp_path / "run"),
                                            "--model", "robossm", "--image-size", str(SIZE), "--prompt-demos", "1",
                                            "--val-demos", "0"], bad, says)
    expect_clear_error(f"eval --offline on {name}",
                       ["eval", "--offline", "--checkpoint", f"m={tiny_checkpoint}", "--bags", str(tmp_path / "bags"),
                        "--tasks", "some_task", "other_task", "--prompt-demos", "1", "--queries", "1",
                        "--out", str(tmp_path / "offline")], bad, says)


@pytest.mark.parametrize("name", ["alias_bomb_9", "alias_bomb_7", "custom_data_int", "chunk_bomb"])
def test_prompt_bags_are_refused_and_the_prompt_kept(bags, tiny_checkpoint, name):
    """What policy_node's prompt does with each (at start-up and at run time: the same code)."""
    file, says = SAYS[name]
    expect_prompt_refusal(tiny_checkpoint, bags["good"], bags[name], name, str(bags[name] / file), says)


def test_a_checkpoint_config_nested_900_levels_is_refused(tiny_checkpoint, tmp_path):
    """json.loads parses ~990 levels (the interpreter's stack was the only limit) and the next walk of
    the value (json.dumps a few frames deeper) raises RecursionError."""
    ckpt = Path(shutil.copytree(tiny_checkpoint, tmp_path / "deep_extra"))
    meta = json.loads((ckpt / "config.json").read_text())
    text = json.dumps(meta | {"extra": "EXTRA"}).replace('"EXTRA"', "[" * 900 + "]" * 900)
    (ckpt / "config.json").write_text(text)
    (tmp_path / "bags").mkdir()
    expect_clear_error("robossm eval --checkpoint config.json nested 900 levels",
                       ["eval", "--checkpoint", f"m={ckpt}", "--bags", str(tmp_path / "bags"), "--seeds", "0",
                        "--episodes", "1", "--out", str(tmp_path / "out")],
                       str(ckpt / "config.json"), "nested too deep")


def test_a_results_line_nested_too_deep_is_skipped_and_the_others_kept(tmp_path, capsys):
    """A line nested past the stack raised RecursionError out of read_jsonl: no evaluation could resume."""
    from robossm_ros.eval.protocol import Point, ResultsFile

    path = tmp_path / "episodes.jsonl"
    p = Point("m", "ck", "libero_object", "t", 2)
    ResultsFile(path).append(p, 0, {"success": True, "score": 1.0, "steps": 3}, {})
    with open(path, "a") as f:
        f.write('{"point": ' + DEEP_JSON + "}\n")
    try:
        with _alarm(HANG_S):
            res = ResultsFile(path)
            res.append(p, 1, {"success": False, "score": 0.0, "steps": 9}, {})
            again = ResultsFile(path)
    except RecursionError as exc:
        record("results line nested too deep", "crash", repr(exc)[:300])
        raise
    lost = 2 - len(again.rows)
    TALLY["records_lost"] += lost
    note = capsys.readouterr().err
    ok = lost == 0 and again.has(p, 0) and again.has(p, 1) and f"{path}:2: ignoring" in note
    record("results line nested too deep", "handled" if ok else "crash", f"lost {lost}; {note[-300:]}")
    assert ok, (again.rows, note)


class _Logger:
    def __init__(self):
        self.lines: list[str] = []

    def warning(self, text: str) -> None:
        self.lines.append(text)


class _Node:
    def __init__(self):
        self.logger = _Logger()

    def get_logger(self):
        return self.logger


@pytest.mark.ros
def test_an_episode_outcome_nested_too_deep_is_ignored_in_one_short_line():
    """The evaluator's `episode_outcome` is open to any publisher on the domain: a message nested past the stack
    raised RecursionError in the callback, which ended the evaluator's spin thread (the run then failed blaming a
    node), and the warning quoted the whole message."""
    from types import SimpleNamespace

    from robossm_ros.ros.orchestrator import Orchestrator

    fake = SimpleNamespace(outcomes={}, node=_Node())
    deep = SimpleNamespace(data='{"episode": 0, "x": ' + DEEP_JSON + "}")
    good = SimpleNamespace(data=json.dumps({"episode": 1, "success": True}))
    try:
        with _alarm(HANG_S):
            Orchestrator._on_outcome(fake, deep)
            Orchestrator._on_outcome(fake, good)
    except RecursionError as exc:
        record("episode_outcome nested too deep", "crash", repr(exc)[:300])
        raise
    lines = fake.node.logger.lines
    ok = list(fake.outcomes) == [1] and len(lines) == 1 and len(lines[0]) < 200 and "malformed" in lines[0]
    record("episode_outcome nested too deep", "handled" if ok else "crash", str(lines)[:300])
    assert ok, (fake.outcomes, lines)
