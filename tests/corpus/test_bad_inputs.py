"""The adversarial corpus, ROS-free part: bad bags, checkpoints and results files (issue 12).

Every bad input is built here, from a good synthetic demo or a tiny checkpoint. Each case goes through
the command a user runs (``robossm bags inspect --check``, ``robossm eval``, ``robossm train``) or the
loader every path shares, and must give one clear line naming the file (and topic / field), never a
traceback or a hang, and must leave everything already written as it was.
"""
from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import shutil
import signal
from pathlib import Path

import numpy as np
import pytest

from robossm_ros.data import bag_read, bag_write
from robossm_ros.data.cli import synthetic_episode
from robossm_ros.data.contract import TopicMap

from .conftest import record, unreadable

SIZE = 32  # the tiny model's image size
HANG_S = 60


def tree_digest(path: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(Path(path).rglob("*")):
        if p.is_file() and not p.is_symlink():
            h.update(str(p.relative_to(path)).encode() + p.read_bytes())
    return h.hexdigest()


@contextlib.contextmanager
def _alarm(seconds: int):
    def on_alarm(signum, frame):
        raise TimeoutError(f"no answer within {seconds} s")

    old = signal.signal(signal.SIGALRM, on_alarm)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def run_cli(argv: list[str]) -> tuple[int | None, str, str]:
    """`robossm ARGV` in this process: (exit code, stdout, stderr); None when it raised (a crash)."""
    from robossm_ros.cli import main

    out, err = io.StringIO(), io.StringIO()
    rc = None
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err), _alarm(HANG_S):
        try:
            rc = main(argv)
        except TimeoutError:
            raise
        except SystemExit as exc:
            rc = exc.code if isinstance(exc.code, int) else 2
        except Exception as exc:  # noqa: BLE001 - a traceback is what this corpus counts as a crash
            import traceback

            err.write("Traceback (most recent call last):\n" + traceback.format_exc() + f"{exc}\n")
    return rc, out.getvalue(), err.getvalue()


def error_lines(stderr: str) -> list[str]:
    """The error messages in stderr (progress bars, redrawn with \\r, left out)."""
    lines = [ln.split("\r")[-1] for ln in stderr.splitlines()]
    return [ln for ln in lines if ln.strip() and "caching demo bags" not in ln and not ln.startswith("  ")]


def expect_clear_error(case: str, argv: list[str], *names: str) -> None:
    """The command must fail with one line per error, each a single line, naming every one of ``names``."""
    try:
        rc, _, err = run_cli(argv)
    except TimeoutError as exc:
        record(case, "hang", str(exc))
        pytest.fail(f"{case}: hang")
    if rc is None or "Traceback" in err:
        record(case, "crash", err[-2000:])
        pytest.fail(f"{case}: traceback\n{err[-3000:]}")
    lines = error_lines(err)
    text = "\n".join(lines)
    hit = [ln for ln in lines if all(n in ln for n in names)]
    if rc == 0 or not hit:
        record(case, "unclear", f"rc={rc} stderr={text!r}")
        pytest.fail(f"{case}: rc={rc}, no single line naming {names}:\n{text}")
    record(case, "clear_error", hit[0])


# ------------------------------------------------------------------------------------------ bags

@pytest.fixture(scope="module")
def good_episode():
    return synthetic_episode(steps=8, image_size=SIZE, seed=3)


@pytest.fixture(scope="module")
def corpus(tmp_path_factory, good_episode):
    """A directory of bad bags (and one good one), built once."""
    from tests.data.bag_helpers import demo_streams, write_raw_bag

    root = tmp_path_factory.mktemp("bad_bags")
    good = bag_write.write_episode(root / "good", good_episode)
    mcap = next(good.glob("*.mcap"))
    data = mcap.read_bytes()
    bags = {"good": good}

    def copy(name):
        shutil.copytree(good, root / name)
        return root / name

    b = copy("truncated")
    (b / mcap.name).write_bytes(data[: len(data) // 2])
    bags["truncated"] = b
    b = copy("corrupt")
    mid = len(data) // 2
    (b / mcap.name).write_bytes(data[:mid] + bytes(255 - x for x in data[mid:mid + 256]) + data[mid + 256:])
    bags["corrupt"] = b
    b = copy("empty_mcap")
    (b / mcap.name).write_bytes(b"")
    bags["empty_mcap"] = b
    (root / "empty_dir").mkdir()
    bags["empty_dir"] = root / "empty_dir"
    b = copy("no_metadata")
    (b / "metadata.yaml").unlink()
    bags["no_metadata"] = b
    b = copy("missing_file")
    (b / mcap.name).unlink()
    bags["missing_file"] = b
    bags["missing_topic"] = write_raw_bag(root / "missing_topic", demo_streams(good_episode, drop="wrist_image"))
    bags["wrong_encoding"] = write_raw_bag(root / "wrong_encoding", demo_streams(good_episode, encoding="bgr8"))
    bags["short_stream"] = write_raw_bag(root / "short_stream", demo_streams(good_episode, short="action", with_info=True))
    bags["wrong_size"] = bag_write.write_episode(root / "wrong_size", synthetic_episode(steps=6, image_size=16, seed=4))
    streams = demo_streams(good_episode, with_info=True)
    first = streams[TopicMap().resolve("agentview_image")][1][0][1]
    first.height = first.width = 65535  # over 32x32 of data: a 1.43 TiB array if believed (issue 20)
    bags["huge_image_header"] = write_raw_bag(root / "huge_image_header", streams)
    for name, field, t, c, v in [("nan_joint", "joint_pos", 2, 3, float("nan")),
                                 ("inf_action", "actions", 5, 0, float("inf")),
                                 ("huge_joint_1e38", "gripper", 1, 1, 1e38),
                                 ("huge_joint_1e300", "joint_pos", 0, 0, 1e300),
                                 ("huge_action", "actions", 3, 6, -1e300)]:
        ep = synthetic_episode(steps=8, image_size=SIZE, seed=3)
        getattr(ep, field)[t, c] = v
        bag_write._write_bag(root / name, ep, TopicMap())  # what another recorder could write: unchecked
        bags[name] = root / name
    meta_text = (good / "metadata.yaml").read_text()
    b = copy("custom_data_list")  # issue 20: a TypeError in every reader
    (b / "metadata.yaml").write_text(meta_text.replace("  custom_data:\n",
                                                       "  custom_data: [1, 2, 3]\n  old_custom_data:\n"))
    bags["custom_data_list"] = b
    b = copy("deep_metadata")
    (b / "metadata.yaml").write_text(meta_text + "  deep: " + "[" * 100 + "]" * 100 + "\n")
    bags["deep_metadata"] = b
    b = copy("huge_metadata")
    (b / "metadata.yaml").write_text(meta_text + "#" * 2_000_000 + "\n")
    bags["huge_metadata"] = b
    b = copy("fifo_storage")  # the storage file metadata.yaml lists is a FIFO: opening it blocked for ever
    (b / mcap.name).unlink()
    os.mkfifo(b / mcap.name)
    bags["fifo_storage"] = b
    os.mkfifo(root / "fifo.mcap")  # `robossm bags inspect fifo.mcap` blocked for ever
    bags["fifo_mcap"] = root / "fifo.mcap"
    loop = root / "loop_dir"
    shutil.copytree(good, loop / "task" / "demo_000")
    (loop / "task" / "back_up").symlink_to(loop)
    (loop / "task" / "again").symlink_to(loop / "task")
    bags["loop_dir"] = loop
    only = root / "loop_only"
    only.mkdir()
    (only / "l").symlink_to(only)
    bags["loop_only"] = only
    return root, bags


BAG_CASES = [  # (bag, what the one line must also say)
    ("truncated", "truncated or corrupt"),
    ("corrupt", ""),
    ("empty_mcap", ""),
    ("empty_dir", "no rosbag2 bags found"),
    ("no_metadata", "metadata.yaml"),
    ("missing_file", "missing"),
    ("missing_topic", "/camera/wrist/image_raw"),
    ("wrong_encoding", "'bgr8'"),
    ("short_stream", "unequal stream lengths"),
    ("huge_image_header", "do not fit 65535x65535 rgb8"),
    ("nan_joint", "field 'joint_pos' must be finite"),
    ("inf_action", "field 'actions' must be finite"),
    ("huge_joint_1e38", "field 'gripper' must be at most 1e+06"),
    ("huge_joint_1e300", "field 'joint_pos' must be at most 1e+06"),
    ("huge_action", "field 'actions' must be at most 1e+06"),
    ("loop_only", "no rosbag2 bags found"),
    ("custom_data_list", "field 'custom_data' must be a mapping"),
    ("deep_metadata", "nested deeper than 32 levels"),
    ("huge_metadata", "more than the 1000000 a metadata.yaml may have"),
    ("fifo_storage", "not a regular file"),
    ("fifo_mcap", "not a regular file"),
]


@pytest.mark.parametrize("name,says", BAG_CASES, ids=[c[0] for c in BAG_CASES])
def test_bags_inspect_check(corpus, name, says):
    root, bags = corpus
    before = {k: tree_digest(v) for k, v in bags.items() if v.is_dir() and k != "loop_dir"}
    expect_clear_error(f"bags inspect --check {name}", ["bags", "inspect", "--check", str(bags[name])],
                       str(bags[name]), says)
    assert before == {k: tree_digest(v) for k, v in bags.items() if v.is_dir() and k != "loop_dir"}


def test_a_symlink_loop_with_a_bag_in_it_is_inspected_once(corpus):
    root, bags = corpus
    try:
        rc, out, err = run_cli(["bags", "inspect", "--check", str(bags["loop_dir"])])
    except TimeoutError as exc:
        record("bags inspect loop_dir", "hang", str(exc))
        raise
    ok = rc == 0 and out.count("check: OK") == 1 and "Traceback" not in err
    record("bags inspect loop_dir (a loop around one good bag)", "handled" if ok else "crash", err[-500:])
    assert ok, (rc, out, err)


PROMPT_CASES = [("wrong_size", "expected 32x32"), ("nan_joint", "must be finite"),
                ("huge_joint_1e38", "at most 1e+06"), ("missing_topic", "/camera/wrist/image_raw"),
                ("loop_only", "no rosbag2 bags found"),
                ("huge_image_header", "images are 65535x65535 (HxW), expected 32x32"),
                ("custom_data_list", "field 'custom_data' must be a mapping"), ("fifo_mcap", "not a regular file"),
                ("fifo_storage", "not a regular file")]


def expect_prompt_refusal(checkpoint, good, bad, name: str, *says: str):
    """A policy_node prompt of ``good`` told to add ``bad``: one clear line containing every ``says``, and the
    prompt as it was (at start-up and at run time the node runs the same code). Returns the prompt manager."""
    from robossm_ros.models.checkpoint import load_policy
    from robossm_ros.nodes.prompt import PromptManager

    pm = PromptManager(load_policy(checkpoint), image_size=(SIZE, SIZE))
    pm.set_sources([str(good)])
    state = pm.fresh_state()
    try:
        with _alarm(HANG_S):
            pm.set_sources([str(good), str(bad)])
    except TimeoutError as exc:
        record(f"prompt {name}", "hang", str(exc))
        raise
    except ValueError as exc:
        msg = str(exc)
        clear = all(s in msg for s in says) and "\n" not in msg
        record(f"prompt {name}", "clear_error" if clear else "unclear", msg)
        assert clear, msg
    else:
        record(f"prompt {name}", "unclear", "accepted")
        pytest.fail(f"prompt bag {name} was accepted")
    assert pm.sources == [str(good)] and pm.n_demos == 1  # the prompt as it was
    assert pm.fresh_state().steps == state.steps
    return pm


@pytest.mark.parametrize("name,says", PROMPT_CASES, ids=[c[0] for c in PROMPT_CASES])
def test_prompt_bags_are_refused_naming_the_bag(corpus, tiny_checkpoint, name, says):
    """What policy_node's prompt does with each (at start-up and at run time: the same code)."""
    root, bags = corpus
    expect_prompt_refusal(tiny_checkpoint, bags["good"], bags[name], name, str(bags[name]), says)


def test_an_unreadable_bag_directory_is_named(corpus, tiny_checkpoint, open_tmp):
    """A bag directory chmod 000 raised PermissionError (issue 20): one line naming the directory, from the
    bag itself, from the folder above it, and as a prompt bag."""
    from robossm_ros.models.checkpoint import load_policy
    from robossm_ros.nodes.prompt import PromptManager

    root, bags = corpus
    task = open_tmp / "task"
    locked = Path(shutil.copytree(bags["good"], task / "demo_000"))
    pm = PromptManager(load_policy(tiny_checkpoint), image_size=(SIZE, SIZE))
    with unreadable(locked):
        for case, path in (("the bag", locked), ("its folder", task)):
            expect_clear_error(f"bags inspect --check an unreadable bag ({case})",
                               ["bags", "inspect", "--check", str(path)], str(locked), "Permission denied")
        with pytest.raises(ValueError) as exc:
            pm.set_sources([str(locked)])
    msg = str(exc.value)
    record("prompt: an unreadable bag directory", "clear_error" if "Permission denied" in msg else "unclear", msg)
    assert str(locked) in msg and "Permission denied" in msg and "\n" not in msg, msg
    assert pm.n_demos == 0


def _task_dir(tmp_path, bags, *names):
    """tmp_path/bags/some_task/demo_000, demo_001, ...: copies of the corpus bags ``names``."""
    d = tmp_path / "bags" / "some_task"
    d.mkdir(parents=True)
    for i, name in enumerate(names):
        shutil.copytree(bags[name], d / f"demo_{i:03d}")
    return d


def test_train_on_a_bag_with_an_inf_action_names_the_bag(corpus, tmp_path):
    root, bags = corpus
    d = _task_dir(tmp_path, bags, "good", "inf_action")
    expect_clear_error("train on an inf action", ["train", "--bags", str(tmp_path / "bags"), "--out",
                                                  str(tmp_path / "run"), "--model", "robossm",
                                                  "--image-size", str(SIZE)],
                       str(d / "demo_001"), "field 'actions' must be finite")


def test_train_with_too_few_demos_for_the_prompt_or_poses_for_the_aux_loss_says_so(corpus, tmp_path):
    root, bags = corpus
    _task_dir(tmp_path, bags, "good", "good")
    base = ["train", "--bags", str(tmp_path / "bags"), "--out", str(tmp_path / "run"), "--model", "robossm",
            "--image-size", str(SIZE), "--val-demos", "0"]
    expect_clear_error("train: fewer demos than the prompt needs", base + ["--prompt-demos", "2"],
                       "task '", "prompt_demos=2 needs 2")
    expect_clear_error("train: aux loss on bags without object poses", base + ["--prompt-demos", "1",
                       "--aux-objects", "0.1"], "aux_objects=0.1", "/object_poses")


# ----------------------------------------------------------------------------------- checkpoints

@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory, tiny_checkpoint):
    import torch
    from safetensors.torch import load_file, save_file

    root = tmp_path_factory.mktemp("bad_ckpts")
    out = {}

    def copy(name):
        shutil.copytree(tiny_checkpoint, root / name)
        return root / name

    c = copy("future_version")
    meta = json.loads((c / "config.json").read_text())
    (c / "config.json").write_text(json.dumps(meta | {"format_version": 99}))
    out["future_version"] = (c, "config.json", "'format_version' is 99")
    c = copy("truncated_weights")
    w = (c / "model.safetensors").read_bytes()
    (c / "model.safetensors").write_bytes(w[: len(w) // 3])
    out["truncated_weights"] = (c, "model.safetensors", "safetensors")
    c = copy("nan_weight")
    t = {k: v.clone() for k, v in load_file(str(c / "model.safetensors")).items()}  # not the mmap we overwrite
    t["head.2.weight"][0, 0] = float("nan")
    save_file(t, str(c / "model.safetensors"), metadata={"format": "pt"})
    out["nan_weight"] = (c, "model.safetensors", "'head.2.weight' has 1 non-finite")
    c = copy("pickle_renamed")
    t = {k: v.clone() for k, v in load_file(str(c / "model.safetensors")).items()}
    torch.save(t, str(c / "model.safetensors"))  # a pickle renamed model.safetensors
    out["pickle_renamed"] = (c, "model.safetensors", "not a readable safetensors file")
    c = copy("no_config")
    (c / "config.json").unlink()
    out["no_config"] = (c, "config.json", "missing checkpoint file")
    c = copy("bad_json")
    (c / "config.json").write_text('{"format_version": 1, "model_')
    out["bad_json"] = (c, "config.json", "not valid JSON")
    out["missing"] = (root / "does_not_exist", "", "not a checkpoint directory")
    for name, edit, says in [  # issue 20
        ("float_size", lambda m: m["config"].update(d_model=32.0), "key 'config.d_model' must be an integer"),
        ("huge_size", lambda m: m["config"].update(d_model=1_000_000), "key 'config.d_model' is 1000000"),
        ("tiny_std", lambda m: m["normalization"]["actions"].update(std=[1e-40] * 7), "actions.std must be >= 1e-06"),
        ("null_normalization", lambda m: m.update(normalization=None), "key 'normalization' is null")]:
        c = copy(name)
        meta = json.loads((c / "config.json").read_text())
        edit(meta)
        (c / "config.json").write_text(json.dumps(meta))
        out[name] = (c, "config.json", says)
    c = copy("deep_json")
    (c / "config.json").write_text('{"format_version": 1, "extra": ' + "[" * 100_000 + "]" * 100_000 + "}")
    out["deep_json"] = (c, "config.json", "nested too deep")
    return out


CKPT_CASES = ["future_version", "truncated_weights", "nan_weight", "pickle_renamed", "no_config", "bad_json",
              "missing", "float_size", "huge_size", "tiny_std", "null_normalization", "deep_json"]


@pytest.mark.parametrize("name", CKPT_CASES)
def test_bad_checkpoints(checkpoints, corpus, tmp_path, name):
    """Loaded by every path (`robossm eval`, the node, eval --over-ros): one line naming the file."""
    from robossm_ros.models.checkpoint import CheckpointError, load_policy

    path, file, says = checkpoints[name]
    before = tree_digest(path) if path.exists() else None
    with pytest.raises(CheckpointError) as exc:
        load_policy(path)
    msg = str(exc.value)
    assert str(path / file if file else path).rstrip("/") in msg and says in msg and "\n" not in msg, msg
    (tmp_path / "bags").mkdir()
    expect_clear_error(f"robossm eval --checkpoint {name}",
                       ["eval", "--checkpoint", f"m={path}", "--bags", str(tmp_path / "bags"), "--seeds", "0",
                        "--episodes", "1", "--out", str(tmp_path / "out")], str(path), says)
    assert (tree_digest(path) if path.exists() else None) == before


def test_an_unreadable_weights_file_says_permission_denied(tiny_checkpoint, corpus, open_tmp):
    """model.safetensors chmod 000 was reported as "No such file or directory", and `robossm train
    --init-from` on it printed a traceback (issue 20)."""
    from robossm_ros.models.checkpoint import CheckpointError, load_policy

    root, bags = corpus
    ckpt = Path(shutil.copytree(tiny_checkpoint, open_tmp / "ckpt"))
    task = open_tmp / "bags" / "some_task"
    for i in range(2):
        shutil.copytree(bags["good"], task / f"demo_{i:03d}")
    weights = ckpt / "model.safetensors"
    with unreadable(weights):
        with pytest.raises(CheckpointError) as exc:
            load_policy(ckpt)
        expect_clear_error("train --init-from a checkpoint with unreadable weights",
                           ["train", "--bags", str(open_tmp / "bags"), "--out", str(open_tmp / "run"), "--model",
                            "robossm", "--image-size", str(SIZE), "--prompt-demos", "1", "--val-demos", "0",
                            "--init-from", str(ckpt)], str(weights), "Permission denied")
    assert str(exc.value) == f"{weights}: cannot be read (Permission denied)", exc.value


# ------------------------------------------------------------------------------------ results file

def test_a_half_written_results_line_loses_nothing(tmp_path):
    from robossm_ros.eval.protocol import Point, ResultsFile
    from robossm_ros.jsonl import append_jsonl, read_jsonl

    from .conftest import TALLY

    path = tmp_path / "episodes.jsonl"
    p = Point("m", "ck", "libero_object", "t", 2)
    ResultsFile(path).append(p, 0, {"success": True, "score": 1.0, "steps": 3}, {})
    with open(path, "a") as f:
        f.write('{"point": "killed mid-wr')  # the run was killed here
    res = ResultsFile(path)
    res.append(p, 1, {"success": False, "score": 0.0, "steps": 9}, {})
    again = ResultsFile(path)
    lost = 2 - len(again.rows)
    TALLY["records_lost"] += lost
    append_jsonl(tmp_path / "other.jsonl", {"a": 1})
    (tmp_path / "other.jsonl").write_bytes((tmp_path / "other.jsonl").read_bytes() + b'{"b": ')
    append_jsonl(tmp_path / "other.jsonl", {"c": 3})
    rows = read_jsonl(tmp_path / "other.jsonl", quiet=True)
    ok = lost == 0 and again.has(p, 0) and again.has(p, 1) and rows == [{"a": 1}, {"c": 3}]
    record("half-written episodes.jsonl line", "handled" if ok else "crash", f"lost {lost}")
    assert ok, (again.rows, rows)


def test_bad_bag_reads_leave_the_files_alone(corpus):
    """Reading never modifies a bag (no repair in place, no lock or index file left behind)."""
    root, bags = corpus
    before = {k: tree_digest(v) for k, v in bags.items() if k not in ("loop_dir",)}
    for name, path in bags.items():
        if name in ("loop_dir", "loop_only", "empty_dir"):
            continue
        with contextlib.suppress(ValueError):
            bag_read.read_episode(path)
    assert before == {k: tree_digest(v) for k, v in bags.items() if k not in ("loop_dir",)}
    assert sorted(os.listdir(root)) == sorted(p.name for p in bags.values())
    assert np.isfinite(bag_read.read_episode(bags["good"]).proprio).all()
