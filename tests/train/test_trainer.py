import dataclasses
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from robossm_ros.data.bag_write import write_episode
from robossm_ros.data.cli import synthetic_episode
from robossm_ros.models.checkpoint import load_policy
from robossm_ros.models.normalization import STD_FLOOR
from robossm_ros.train.config import TrainConfig
from robossm_ros.train.dataset import collate
from robossm_ros.train.trainer import Trainer, recorded_config


def _cfg(bags, out, **kw):
    base = dict(bags=[str(bags)], out=str(out), size="tiny", epochs=2, batch_size=2, prompt_demos=1,
                val_demos=1, lr=1e-3, lr_min=1e-4, max_batches=3, image_size=32, cache_dir=str(out.parent / "cache"))
    return TrainConfig(**{**base, **kw})


def _weights(path):
    return {k: v.clone() for k, v in load_policy(path).state_dict().items()}


def test_train_writes_checkpoint_log_and_config(demo_bags, tmp_path):
    metrics = Trainer(_cfg(demo_bags, tmp_path / "run"), quiet=True).run()
    assert metrics["epoch"] == 2 and metrics["step"] == 6
    run = tmp_path / "run"
    log = (run / "log.csv").read_text().splitlines()
    assert log[0].startswith("epoch,step,train_loss") and len(log) == 3
    info = json.loads((run / "last" / "config.json").read_text())
    assert info["extra"]["train_prompt_demos"] == 1 and info["normalization"] is not None
    recorded = info["extra"]["train_config"]  # no path of this machine: relative to the run directory
    assert recorded["out"] == "." and recorded["bags"] == [os.path.relpath(demo_bags.resolve(), run.resolve())]
    assert recorded["render_detail"] == [""]  # which renderer made the training images: these bags say none
    assert recorded["render_revision"] == []
    assert (run / "last" / "optimizer.safetensors").is_file()
    assert all(torch.isfinite(v).all() for v in _weights(run / "last").values())


def test_checkpoints_record_paths_relative_to_the_run_directory():
    cfg = TrainConfig(bags=["/data/demos/libero_object", "/data/more"], out="/data/runs/robossm", size="tiny",
                      cache_dir="/data/runs/cache", encoder_from="pretrained:robossm_libero_object")
    recorded = recorded_config(cfg)
    assert recorded["out"] == "." and recorded["bags"] == ["../../demos/libero_object", "../../more"]
    assert recorded["cache_dir"] == "../cache" and recorded["encoder_from"] == "pretrained:robossm_libero_object"
    assert recorded_config(TrainConfig(out="/data/runs/r", size="tiny"))["cache_dir"] == ""  # unset stays unset
    assert {k: v for k, v in recorded.items() if k not in ("out", "bags", "cache_dir")} == \
        {k: v for k, v in dataclasses.asdict(cfg).items() if k not in ("out", "bags", "cache_dir")}


def test_resume_equals_uninterrupted(demo_bags, tmp_path):
    kw = dict(epochs=2, max_batches=2)
    Trainer(_cfg(demo_bags, tmp_path / "a", **kw), quiet=True).run()
    # an interrupted run: stops after epoch 1 of 2 (same schedule), then a new process resumes it
    t = Trainer(_cfg(demo_bags, tmp_path / "b", **kw), quiet=True)
    t.cfg.epochs = 1
    t.run()
    t2 = Trainer(_cfg(demo_bags, tmp_path / "b", **kw), quiet=True)
    t2.run()
    assert t2.epoch == 2 and t2.step == 4
    a, b = _weights(tmp_path / "a" / "last"), _weights(tmp_path / "b" / "last")
    assert a.keys() == b.keys()
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=0, msg=k)


def _set_loss(t):
    t.train_set.set_epoch(0)
    with torch.no_grad():
        return sum(float(t.policy(collate([t.train_set[k]]))[0]) for k in range(len(t.train_set))) / len(t.train_set)


def test_training_reduces_loss(demo_bags, tmp_path):
    t = Trainer(_cfg(demo_bags, tmp_path / "r", epochs=8, max_batches=0, augment=False, lr=3e-3, lr_min=1e-3),
                quiet=True)
    before = _set_loss(t)
    t.run()
    after = _set_loss(t)
    assert after < 0.75 * before, (before, after)


def test_a_constant_proprio_and_action_axis_trains(tmp_path):
    """An axis that never moves in the training demos (a joint held still, an action an expert never uses)
    has std 0: normalisation floors it instead of dividing by zero, so training runs and stays finite."""
    for d in range(3):
        ep = synthetic_episode(steps=16 + 3 * d, image_size=32, seed=d, noise=0)
        ep.joint_pos[:, 6] = 0.1  # proprio axis 6
        ep.actions[:, 3] = 0.0  # action axis 3 (a rotation the expert never commands)
        ep.info = dataclasses.replace(ep.info, suite="synthetic", task="still", language="hold still",
                                      init_state_index=d)
        write_episode(tmp_path / "bags" / "still" / f"demo_{d:03d}", ep)
    t = Trainer(_cfg(tmp_path / "bags", tmp_path / "run"), quiet=True)
    assert t.stats["proprio"]["std"][6] == STD_FLOOR and t.stats["actions"]["std"][3] == STD_FLOOR
    metrics = t.run()
    assert math.isfinite(metrics["train_loss"]) and math.isfinite(metrics["val_loss"])
    assert all(torch.isfinite(v).all() for v in _weights(tmp_path / "run" / "last").values())
    policy = load_policy(tmp_path / "run" / "last")
    state = policy.prefill([ep])
    action, _ = policy.step({"agentview": ep.agentview[0], "wrist": ep.wrist[0], "proprio": ep.proprio[0]}, state)
    assert np.all(np.isfinite(action))


def test_bad_config_is_rejected(demo_bags, tmp_path):
    with pytest.raises(ValueError, match="model="):
        TrainConfig(model="gpt")
    with pytest.raises(ValueError, match="prompt_demos"):
        TrainConfig(prompt_demos=0)
    with pytest.raises(ValueError, match="training task 'nope'"):
        Trainer(_cfg(demo_bags, tmp_path / "x", tasks=["nope"]), quiet=True)
    with pytest.raises(ValueError, match="no rosbag2 bags"):
        Trainer(_cfg(Path(__file__).parent, tmp_path / "y"), quiet=True)


@pytest.mark.parametrize("encoder", ["end_to_end", "frozen"])
def test_ddp_two_processes_train_the_same_model(demo_bags, tmp_path, encoder):
    """torchrun --nproc-per-node 2 (gloo) == one process on the same data, same global batch (both the
    end-to-end path and frozen-encoder training from the feature cache, which rank 0 builds)."""
    Trainer(_cfg(demo_bags, tmp_path / "one", epochs=1, augment=True, encoder=encoder), quiet=True).run()
    env = dict(os.environ, OMP_NUM_THREADS="1")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2",
           "-m", "robossm_ros.cli", "train", "--bags", str(demo_bags), "--out", str(tmp_path / "two"),
           "--size", "tiny", "--image-size", "32", "--epochs", "1", "--batch-size", "2", "--prompt-demos", "1", "--val-demos", "1",
           "--lr", "1e-3", "--lr-min", "1e-4", "--max-batches", "3", "--cache-dir", str(tmp_path / "ddp" / "cache"),
           "--threads", "1", "--encoder", encoder]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    # the loss of every global batch is the same (this catches a wrong sample split or loss weighting)
    loss_one = [float(r.split(",")[2]) for r in (tmp_path / "one" / "log.csv").read_text().splitlines()[1:]]
    loss_two = [float(r.split(",")[2]) for r in (tmp_path / "two" / "log.csv").read_text().splitlines()[1:]]
    assert loss_one == pytest.approx(loss_two, rel=1e-5)
    # and so are the weights; Adam divides by sqrt(v), so a gradient component that (nearly) cancels to 0
    # can flip sign on rounding and move by up to ~lr per step: the tolerance is one lr step (1e-3 here)
    a, b = _weights(tmp_path / "one" / "last"), _weights(tmp_path / "two" / "last")
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=1e-3, msg=k)
    close = sum(int((a[k] - b[k]).abs().le(1e-5).sum()) for k in a)
    assert close >= 0.999 * sum(v.numel() for v in a.values())
