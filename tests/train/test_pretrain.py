"""Frame-level encoder pre-training on object positions (robossm_ros/train/pretrain.py)."""
import csv

import numpy as np
import pytest
import torch

from robossm_ros.models.checkpoint import load_policy, read_checkpoint_info
from robossm_ros.train.config import TrainConfig
from robossm_ros.train.pretrain import EncoderPretrainer, FrameSet
from robossm_ros.train.trainer import Trainer


def _cfg(bags, out, **kw):
    base = dict(stage="encoder", bags=[str(bags)], out=str(out), size="tiny", epochs=2, batch_size=8,
                val_demos=1, lr=3e-3, lr_min=1e-4, image_size=32, cache_dir=str(out.parent / "cache"))
    return TrainConfig(**{**base, **kw})


def _weights(module):
    return {k: v.detach().clone() for k, v in module.state_dict().items()}


def test_a_stage_name_outside_the_list_is_refused():
    with pytest.raises(ValueError, match="stage='frames'"):
        TrainConfig(stage="frames")


def test_frames_are_single_steps_with_every_object_s_position(pose_bags, tmp_path):
    t = EncoderPretrainer(_cfg(pose_bags, tmp_path / "r"), quiet=True)
    assert len(t.train_set) == sum(t.cache.episodes[i].length for i in t.train_eps)
    assert len(t.val_set) == sum(t.cache.episodes[i].length for i in t.val_eps)
    batch = t.train_set.batch(np.arange(5), np.random.default_rng(0))
    assert batch["agentview"].shape == (5, 1, 32, 32, 3) and batch["proprio"].shape == (5, 1, 9)
    assert batch["object_pos"].shape == (5, 1, len(t.cache.objects), 3)
    clean = FrameSet(t.cache, t.train_eps).batch(np.arange(5))
    np.testing.assert_array_equal(clean["object_pos"].numpy(), batch["object_pos"].numpy())
    assert not torch.equal(clean["agentview"], batch["agentview"])  # augmented per frame


def test_only_the_encoder_trains_and_its_error_on_the_training_frames_falls(pose_bags, tmp_path):
    # the synthetic bags' positions are random per demo, so only the training frames can be fitted
    cfg = _cfg(pose_bags, tmp_path / "r", epochs=12, augment=False)
    t = EncoderPretrainer(cfg, quiet=True)
    before_backbone, before_head = _weights(t.policy.backbone), _weights(t.policy.head)
    before_cams = _weights(t.policy.encoder.cameras)
    metrics = t.run()
    rows = list(csv.DictReader(open(tmp_path / "r" / "log.csv")))
    assert len(rows) == 12 and float(rows[-1]["train_obj_l1_cm"]) < 0.7 * float(rows[0]["train_obj_l1_cm"])
    assert metrics["val_obj_dist_cm"] >= metrics["val_obj_l1_cm"] > 0  # |e| >= mean |e_i| for a 3-vector
    for k, v in _weights(t.policy.backbone).items():
        assert torch.equal(v, before_backbone[k]), k
    for k, v in _weights(t.policy.head).items():
        assert torch.equal(v, before_head[k]), k
    assert any(not torch.equal(v, before_cams[k]) for k, v in _weights(t.policy.encoder.cameras).items())
    info = read_checkpoint_info(tmp_path / "r" / "last")
    assert info["extra"]["stage"] == "encoder"


def test_the_policy_stage_takes_its_cameras_and_a_rerun_resumes(pose_bags, tmp_path):
    run = tmp_path / "enc"
    EncoderPretrainer(_cfg(pose_bags, run, epochs=1), quiet=True).run()
    saved = load_policy(run / "last")
    again = EncoderPretrainer(_cfg(pose_bags, run, epochs=2), quiet=True)
    again._resume()
    assert again.step == saved_steps(run) and again.epoch == 1
    for k, v in _weights(again.policy).items():
        assert torch.equal(v, _weights(saved)[k]), k
    policy_cfg = TrainConfig(bags=[str(pose_bags)], out=str(tmp_path / "pol"), size="tiny", epochs=1,
                             batch_size=2, prompt_demos=1, val_demos=1, max_batches=1, image_size=32,
                             cache_dir=str(tmp_path / "cache"), encoder="frozen", encoder_from=str(run / "last"))
    trainer = Trainer(policy_cfg, quiet=True)
    for k, v in _weights(trainer.policy.encoder.cameras).items():
        assert torch.equal(v, _weights(saved.encoder.cameras)[k]), k


def saved_steps(run):
    return int(read_checkpoint_info(run / "last")["extra"]["step"])


def test_the_frozen_probe_keeps_the_source_cameras(pose_bags, tmp_path):
    src = tmp_path / "src"
    EncoderPretrainer(_cfg(pose_bags, src, epochs=1), quiet=True).run()
    probe = EncoderPretrainer(_cfg(pose_bags, tmp_path / "probe", epochs=2, encoder="frozen",
                                   encoder_from=str(src / "last")), quiet=True)
    probe.run()
    want = _weights(load_policy(src / "last").encoder.cameras)
    for k, v in _weights(probe.policy.encoder.cameras).items():
        assert torch.equal(v, want[k]), k


def test_bags_without_poses_are_refused_by_name(demo_bags, tmp_path):
    with pytest.raises(ValueError, match="records object poses"):
        EncoderPretrainer(_cfg(demo_bags, tmp_path / "r"), quiet=True)


def test_the_set_loss_is_blind_to_which_object_is_which():
    from robossm_ros.train.auxiliary import ObjectSetHead, match_sets
    pts = np.array([[[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]])
    objs = np.array([[[0.9, 0, 0], [np.nan] * 3, [0.1, 0, 0]]])  # object 1 absent
    valid = np.isfinite(objs).all(-1)
    np.testing.assert_array_equal(match_sets(pts, np.nan_to_num(objs), valid), [[1, -1, 0]])
    head = ObjectSetHead(4, slots=3, center=np.zeros(3), weight=1.0)
    h = torch.randn(2, 3, 4)
    target = torch.randn(2, 3, 5, 3) * 0.1
    target[0, :, 2] = float("nan")
    batch = {"object_pos": target, "mask": torch.ones(2, 3, dtype=torch.bool)}
    loss, m = head(h, batch)
    shuffled = {"object_pos": target[:, :, [3, 0, 4, 2, 1]], "mask": batch["mask"]}
    loss2, _ = head(h, shuffled)
    assert torch.allclose(loss, loss2) and m["aux_l1_cm"] > 0  # the same set in another order: the same loss
    loss.backward()
    assert head.proj.weight.grad.abs().sum() > 0


def test_the_encoder_stage_fits_the_identity_free_set(pose_bags, tmp_path):
    cfg = _cfg(pose_bags, tmp_path / "r", epochs=12, augment=False, object_targets="set")
    metrics = EncoderPretrainer(cfg, quiet=True).run()
    rows = list(csv.DictReader(open(tmp_path / "r" / "log.csv")))
    assert float(rows[-1]["train_obj_l1_cm"]) < 0.7 * float(rows[0]["train_obj_l1_cm"])
    assert metrics["val_obj_dist_cm"] >= metrics["val_obj_l1_cm"] > 0
    with pytest.raises(ValueError, match="object_targets"):
        TrainConfig(object_targets="sorted")
