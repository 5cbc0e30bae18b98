"""Checkpoints: exact round trip for every model type, and a clear error for every way a file can be wrong."""
import json

import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file

from robossm_ros.data.episode import Episode
from robossm_ros.models import (CheckpointError, ICRTConfig, ICRTPolicy, RoboSSMConfig, RoboSSMPolicy,
                                checkpoint_digest, checkpoint_image_size, load_policy, read_checkpoint_info,
                                save_policy)
from robossm_ros.models.checkpoint import CONFIG_FILE, FORMAT_VERSION, WEIGHTS_FILE
from robossm_ros.models.encoders import TINY_ENCODER


def episode(T, seed=0, size=32):
    r = np.random.default_rng(seed)
    return Episode(r.integers(0, 256, (T, size, size, 3), dtype=np.uint8),
                   r.integers(0, 256, (T, size, size, 3), dtype=np.uint8),
                   r.normal(size=(T, 7)), r.normal(size=(T, 2)), r.uniform(-1, 1, (T, 7)),
                   np.arange(T, dtype=np.int64))


STATS = {"proprio": {"mean": [0.1 * i for i in range(9)], "std": [1.0 + 0.01 * i for i in range(9)]},
         "actions": {"mean": [-0.2 * i for i in range(7)], "std": [0.3 + 0.1 * i for i in range(7)]}}


def policy(kind, variant="icil", dtype=torch.float32):
    torch.manual_seed(0)
    cls, cfg = {"robossm": (RoboSSMPolicy, RoboSSMConfig), "icrt": (ICRTPolicy, ICRTConfig)}[kind]
    p = cls(cfg.from_name("tiny", variant=variant)).to(dtype)
    p.set_normalization(STATS)
    return p


def actions(p, lang=None):
    kw = {"language": lang} if p.config.use_prompts is False or p.config.use_language else {}
    st = p.prefill([episode(6, 1)] if p.config.use_prompts else [], **kw)
    ep = episode(3, 2)
    out = []
    for t in range(3):
        a, st = p.step({"agentview": ep.agentview[t], "wrist": ep.wrist[t], "proprio": ep.proprio[t]}, st)
        out.append(a)
    return np.stack(out)


@pytest.mark.parametrize("kind,variant,dtype", [("robossm", "icil", torch.float32), ("icrt", "icil", torch.float32),
                                                ("robossm", "mtl", torch.float32), ("icrt", "mtl", torch.float32),
                                                ("robossm", "icil-lang", torch.float64)])
def test_round_trip_is_exact(tmp_path, kind, variant, dtype):
    p = policy(kind, variant, dtype)
    save_policy(p, tmp_path / "ckpt", extra={"epoch": 3})
    q = load_policy(tmp_path / "ckpt")
    assert type(q) is type(p) and q.config == p.config and q.name == p.name
    sp, sq = p.state_dict(), q.state_dict()
    assert sp.keys() == sq.keys()
    for k in sp:
        assert sp[k].dtype == sq[k].dtype and torch.equal(sp[k], sq[k]), k
    assert q.normalization_stats() == p.normalization_stats()
    lang = np.linspace(-1, 1, 384)
    np.testing.assert_array_equal(actions(p, lang), actions(q, lang))
    info = read_checkpoint_info(tmp_path / "ckpt" / CONFIG_FILE)
    assert info["extra"] == {"epoch": 3} and info["format_version"] == FORMAT_VERSION
    assert load_policy(tmp_path / "ckpt" / WEIGHTS_FILE).config == p.config  # either file names the checkpoint
    assert len(checkpoint_digest(tmp_path / "ckpt")) == 64


def test_unset_normalisation_is_saved_as_the_identity(tmp_path):
    """A checkpoint always carries its statistics: a never-set normaliser is written as mean 0, std 1 (it
    used to be written as null, and a null was served unnormalised without a word; now refused)."""
    p = RoboSSMPolicy(RoboSSMConfig.from_name("tiny"))
    save_policy(p, tmp_path)
    stats = json.loads((tmp_path / CONFIG_FILE).read_text())["normalization"]
    assert stats == {"proprio": {"mean": [0.0] * 9, "std": [1.0] * 9}, "actions": {"mean": [0.0] * 7, "std": [1.0] * 7}}
    q = load_policy(tmp_path)
    assert q.normalization_stats() == p.normalization_stats()
    np.testing.assert_array_equal(actions(p), actions(q))


def test_weights_file_is_safetensors_without_normalizer(tmp_path):
    save_policy(policy("robossm"), tmp_path)
    tensors = load_file(tmp_path / WEIGHTS_FILE)
    assert not any(k.startswith("normalizer.") for k in tensors)
    assert not any(p.suffix in (".pt", ".pth", ".pkl") for p in tmp_path.iterdir())


@pytest.fixture()
def saved(tmp_path):
    save_policy(policy("robossm"), tmp_path / "c")
    return tmp_path / "c"


def edit_json(path, fn):
    meta = json.loads((path / CONFIG_FILE).read_text())
    fn(meta)
    (path / CONFIG_FILE).write_text(json.dumps(meta))


def edit_weights(path, fn):
    t = load_file(path / WEIGHTS_FILE)
    fn(t)
    save_file(t, path / WEIGHTS_FILE)


JSON_CASES = [
    ("missing format_version", lambda m: m.pop("format_version"), "missing key 'format_version'"),
    ("other format version", lambda m: m.update(format_version=FORMAT_VERSION + 1), "format_version"),
    ("unknown model type", lambda m: m.update(model_type="rnn"), "model_type"),
    ("missing config", lambda m: m.pop("config"), "missing key 'config'"),
    ("unknown config field", lambda m: m["config"].update(n_heads=3), r"config.*n_heads"),
    ("missing config field", lambda m: m["config"].pop("d_state"), r"config.*d_state"),
    ("bad config value", lambda m: m["config"].update(loss="huber"), r"config.*loss"),
    ("bad encoder", lambda m: m["config"]["encoder"].pop("cnn_width"), r"config.*encoder"),
    ("bad normalisation", lambda m: m["normalization"]["actions"].update(std=[0.0] * 7), r"normalization.*std"),
    ("bad dtype", lambda m: m.update(dtype="int8"), "dtype"),
    ("shape via config", lambda m: m["config"].update(d_model=48), r"shape"),
    # issue 20: each used to fail inside the model's construction (TypeError, RuntimeError) or be served
    ("float size", lambda m: m["config"].update(d_model=32.0), r"key 'config\.d_model' must be an integer, got 32\.0"),
    ("huge size", lambda m: m["config"].update(d_model=1_000_000),
     r"key 'config\.d_model' is 1000000; a checkpoint's sizes lie in \[0, 4096\]"),
    ("huge encoder size", lambda m: m["config"]["encoder"].update(cnn_width=10**9), r"config\.encoder\.cnn_width"),
    ("string size", lambda m: m["config"].update(n_layer="2"), r"config\.n_layer.*integer"),
    ("bool flag as int", lambda m: m["config"].update(use_prompts=1), r"config\.use_prompts.*true or false"),
    ("sizes in range, weights not", lambda m: m["config"].update(d_model=4096, n_layer=64, expand=8),
     r"missing weight key"),  # refused from the file's header: the 108 GB model is never allocated
    ("null normalisation", lambda m: m.update(normalization=None), r"key 'normalization' is null"),
    ("tiny std", lambda m: m["normalization"]["actions"].update(std=[1e-40] * 7), r"normalization.*actions\.std.*1e-06"),
    ("inf std", lambda m: m["normalization"]["proprio"].update(std=[float("inf")] * 9), r"normalization.*proprio\.std"),
]


@pytest.mark.parametrize("name,fn,match", JSON_CASES, ids=[c[0] for c in JSON_CASES])
def test_bad_config_json_names_file_and_key(saved, name, fn, match):
    edit_json(saved, fn)
    with pytest.raises(CheckpointError, match=match) as exc:
        load_policy(saved)
    assert str(saved) in str(exc.value)


def test_a_deep_or_huge_config_json_is_refused_naming_it(saved):
    """Issue 20: nesting 100000 deep raised RecursionError; a config.json over MAX_CONFIG_BYTES is refused
    before it is read."""
    from robossm_ros.models.checkpoint import MAX_CONFIG_BYTES

    cfg = saved / CONFIG_FILE
    cfg.write_text('{"format_version": 1, "extra": ' + "[" * 100_000 + "]" * 100_000 + "}")
    with pytest.raises(CheckpointError, match=f"{cfg}: not valid JSON \\(nested too deep"):
        load_policy(saved)
    cfg.write_text(" " * (MAX_CONFIG_BYTES + 1) + "{}")
    with pytest.raises(CheckpointError, match=f"{cfg}: {MAX_CONFIG_BYTES + 3} bytes, more than"):
        load_policy(saved)


def rename_one(t):
    k = next(iter(t))
    t[k + "_renamed"] = t.pop(k)


WEIGHT_CASES = [
    ("missing key", lambda t: t.pop("head.2.weight"), r"missing weight key.*head\.2\.weight"),
    ("unexpected key", lambda t: t.update(extra=torch.zeros(1)), r"unexpected weight key.*extra"),
    ("renamed key", rename_one, "missing weight key"),
    ("shape mismatch", lambda t: t.update({"head.2.bias": torch.zeros(8)}), r"head\.2\.bias.*shape"),
    ("dtype mismatch", lambda t: t.update({"head.2.bias": t["head.2.bias"].double()}), r"head\.2\.bias.*float64"),
    # a NaN / inf weight used to load: the node said ready and never answered (issue 12)
    ("nan weight", lambda t: t["head.0.weight"].view(-1).__setitem__(3, float("nan")),
     r"head\.0\.weight.*1 non-finite"),
    ("inf weight", lambda t: t["head.2.bias"].__setitem__(0, float("inf")), r"head\.2\.bias.*non-finite"),
]


@pytest.mark.parametrize("name,fn,match", WEIGHT_CASES, ids=[c[0] for c in WEIGHT_CASES])
def test_bad_weights_name_file_and_key(saved, name, fn, match):
    edit_weights(saved, fn)
    with pytest.raises(CheckpointError, match=match) as exc:
        load_policy(saved)
    assert str(saved / WEIGHTS_FILE) in str(exc.value)


def test_missing_and_corrupt_files(saved, tmp_path):
    with pytest.raises(CheckpointError, match="not a checkpoint directory"):
        load_policy(tmp_path / "nowhere")
    (saved / WEIGHTS_FILE).write_bytes(b"\x00garbage, not safetensors")
    with pytest.raises(CheckpointError, match=f"{WEIGHTS_FILE}.*safetensors"):
        load_policy(saved)
    (saved / CONFIG_FILE).write_text("{not json")
    with pytest.raises(CheckpointError, match=f"{CONFIG_FILE}.*JSON"):
        load_policy(saved)
    (saved / CONFIG_FILE).unlink()
    with pytest.raises(CheckpointError, match=f"{CONFIG_FILE}: missing checkpoint file"):
        load_policy(saved)


def test_other_package_version_warns_but_loads(saved):
    edit_json(saved, lambda m: m.update(package_version="0.0.1"))
    with pytest.warns(UserWarning, match="0.0.1"):
        load_policy(saved)


def test_unserialisable_extra_writes_nothing(tmp_path):
    with pytest.raises(TypeError):
        save_policy(policy("icrt"), tmp_path / "x", extra={"bad": object()})
    assert not (tmp_path / "x" / WEIGHTS_FILE).exists()


def test_unknown_pretrained_name_lists_the_shipped_ones():
    from robossm_ros.models.checkpoint import pretrained_names

    with pytest.raises(CheckpointError, match=r"pretrained:nope: no such shipped checkpoint; shipped: \["):
        load_policy("pretrained:nope")
    assert isinstance(pretrained_names(), list)


def test_the_image_size_a_checkpoint_takes_is_read_from_its_config(tmp_path):
    cfg = ICRTConfig.from_name("tiny", encoder={**TINY_ENCODER, "image_size": 48})
    save_policy(ICRTPolicy(cfg), tmp_path / "ckpt48")
    assert checkpoint_image_size(tmp_path / "ckpt48") == 48
    assert checkpoint_image_size("pretrained:robossm_libero_object") == 64
    meta = json.loads((tmp_path / "ckpt48" / CONFIG_FILE).read_text())
    del meta["config"]["encoder"]["image_size"]
    (tmp_path / "ckpt48" / CONFIG_FILE).write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match=r"config.json: key 'config.encoder.image_size': missing"):
        checkpoint_image_size(tmp_path / "ckpt48")


def test_a_checkpoint_carries_the_gamma_it_is_served_at(saved, tmp_path):
    from robossm_ros.models.conditioning import serving_gamma

    assert load_policy(saved).test_gamma == 1.0  # records none: the trained model
    edit_json(saved, lambda m: m.setdefault("extra", {}).update(test_gamma=0.5))
    p = load_policy(saved)
    assert p.test_gamma == 0.5
    assert serving_gamma(p, 0) == 0.5 and serving_gamma(p, 0.75) == 0.75  # 0: the checkpoint's; else as given
    for bad in (0, 1.5, "half", True):
        edit_json(saved, lambda m, v=bad: m["extra"].update(test_gamma=v))
        with pytest.raises(CheckpointError, match=r"config.json: key 'extra.test_gamma' is .*expected a beta-scaling"):
            load_policy(saved)


def test_eval_over_ros_serves_the_checkpoints_gamma_unless_told(saved):
    from robossm_ros.ros.eval_over_ros import OverRosConfig, resolve_gamma

    edit_json(saved, lambda m: m.setdefault("extra", {}).update(test_gamma=0.5))
    assert resolve_gamma(OverRosConfig(checkpoint=str(saved), prompt_bags="bags")) == 0.5
    assert resolve_gamma(OverRosConfig(checkpoint=str(saved), prompt_bags="bags", gamma=1.0)) == 1.0
