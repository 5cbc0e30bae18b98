"""Frozen-encoder training from camera features computed once (robossm_ros/train/features.py)."""
import numpy as np
import pytest
import torch

from robossm_ros.models.checkpoint import load_policy, read_checkpoint_info, save_policy
from robossm_ros.train.cache import build_cache
from robossm_ros.train.config import TrainConfig
from robossm_ros.train.dataset import Augment, ICILDataset, collate
from robossm_ros.train.factory import untrained_policy
from robossm_ros.train.features import build_feature_cache, feature_key
from robossm_ros.train.trainer import Trainer


def _cfg(bags, out, **kw):
    base = dict(bags=[str(bags)], out=str(out), size="tiny", epochs=2, batch_size=2, prompt_demos=1,
                val_demos=1, lr=1e-3, lr_min=1e-4, max_batches=3, image_size=32,
                cache_dir=str(out.parent / "cache"), threads=1)
    return TrainConfig(**{**base, **kw})


@pytest.fixture()
def cache(demo_bags, tmp_path):
    return build_cache([demo_bags], tmp_path / "cache", 32, quiet=True)


def _policy(seed=0):
    torch.manual_seed(seed)
    p = untrained_policy(TrainConfig(size="tiny", image_size=32))
    p.set_normalization({"proprio": {"mean": [0.0] * 9, "std": [1.0] * 9},
                         "actions": {"mean": [0.0] * 7, "std": [1.0] * 7}})
    return p


def test_features_give_the_loss_the_images_give(cache, tmp_path):
    policy = _policy().double()
    feats = build_feature_cache(cache, policy.encoder.cameras, tmp_path / "f", copies=0, quiet=True)
    eps = list(range(len(cache.episodes)))
    img_set = ICILDataset(cache, eps, 1, seed=3)
    feat_set = ICILDataset(cache, eps, 1, seed=3, features=feats)
    for k in range(3):
        a, b = collate([img_set[k]]), collate([feat_set[k]])
        assert "agentview" not in b and b["agentview_feat"].shape[-1] == policy.config.encoder.camera_feat
        with torch.no_grad():
            la, _ = policy(a)
            lb, _ = policy({**b, "agentview_feat": b["agentview_feat"].double(),
                            "wrist_feat": b["wrist_feat"].double()})
        # features are stored as float32: equal to that rounding
        assert float(la) == pytest.approx(float(lb), rel=1e-5)


def test_cache_key_follows_the_weights_copies_and_augmentation(cache, tmp_path):
    p0, p1 = _policy(0), _policy(1)
    k = feature_key(cache, p0.encoder.cameras, 2, Augment(), 0)
    assert k == feature_key(cache, _policy(0).encoder.cameras, 2, Augment(), 0)
    assert k != feature_key(cache, p1.encoder.cameras, 2, Augment(), 0)
    assert k != feature_key(cache, p0.encoder.cameras, 3, Augment(), 0)
    assert k != feature_key(cache, p0.encoder.cameras, 2, Augment(jitter=0.1), 0)
    a = build_feature_cache(cache, p0.encoder.cameras, tmp_path / "f", copies=2, augment=Augment(), quiet=True)
    b = build_feature_cache(cache, p1.encoder.cameras, tmp_path / "f", copies=2, augment=Augment(), quiet=True)
    assert a.root != b.root and len(list((tmp_path / "f").iterdir())) == 2
    x, y = a.frames(0, 0)["agentview"], a.frames(0, 1)["agentview"]
    assert x.shape == y.shape and not np.allclose(x, y)  # an augmented copy differs from the clean one
    with pytest.raises(ValueError, match="augmentation"):
        build_feature_cache(cache, p0.encoder.cameras, tmp_path / "f", copies=2, augment=None)


def test_frozen_training_keeps_the_source_cameras_and_resumes(demo_bags, tmp_path):
    src = _policy(5)
    save_policy(src, tmp_path / "src")
    kw = dict(encoder="frozen", encoder_from=str(tmp_path / "src"), feature_copies=2)
    Trainer(_cfg(demo_bags, tmp_path / "a", **kw), quiet=True).run()
    t = Trainer(_cfg(demo_bags, tmp_path / "b", **kw), quiet=True)
    t.cfg.epochs = 1
    t.run()
    t2 = Trainer(_cfg(demo_bags, tmp_path / "b", **kw), quiet=True)
    m = t2.run()
    assert m["epoch"] == 2 and np.isfinite(m["val_loss"])
    a, b = load_policy(tmp_path / "a" / "last"), load_policy(tmp_path / "b" / "last")
    for k, v in src.encoder.cameras.state_dict().items():
        torch.testing.assert_close(a.encoder.cameras.state_dict()[k], v, rtol=0, atol=0)
    for k, v in a.state_dict().items():  # resumed == uninterrupted
        torch.testing.assert_close(b.state_dict()[k], v, rtol=0, atol=0, msg=k)
    # the rest of the policy did train
    assert not torch.equal(a.head[0].weight, src.head[0].weight)


def test_frozen_from_an_incompatible_checkpoint_is_a_clear_error(demo_bags, tmp_path):
    other = untrained_policy(TrainConfig(size="tiny", image_size=64))
    save_policy(other, tmp_path / "other")
    with pytest.raises(ValueError, match="other: its camera CNNs do not fit"):
        Trainer(_cfg(demo_bags, tmp_path / "x", encoder="frozen", encoder_from=str(tmp_path / "other")),
                quiet=True)


def test_an_end_to_end_phase_starts_from_every_weight_of_a_frozen_run(demo_bags, tmp_path):
    src = _policy(5)
    save_policy(src, tmp_path / "src")
    Trainer(_cfg(demo_bags, tmp_path / "frozen", encoder="frozen", encoder_from=str(tmp_path / "src"),
                 feature_copies=2), quiet=True).run()
    frozen = load_policy(tmp_path / "frozen" / "last")
    t = Trainer(_cfg(demo_bags, tmp_path / "e2e", init_from=str(tmp_path / "frozen" / "last")), quiet=True)
    for k, v in frozen.state_dict().items():  # before a step: the frozen run's policy, weight for weight
        if not k.startswith("normalizer."):
            torch.testing.assert_close(t.policy.state_dict()[k], v, rtol=0, atol=0, msg=k)
    t.run()
    e2e = load_policy(tmp_path / "e2e" / "last")
    assert read_checkpoint_info(tmp_path / "e2e" / "last")["extra"]["train_config"]["init_from"] == "../frozen/last"
    # end to end: the cameras train now
    assert not torch.equal(e2e.encoder.cameras.state_dict()[next(iter(src.encoder.cameras.state_dict()))],
                           next(iter(src.encoder.cameras.state_dict().values())))


def test_init_from_another_model_type_is_a_clear_error(demo_bags, tmp_path):
    other = untrained_policy(TrainConfig(model="icrt", size="tiny", image_size=32))
    save_policy(other, tmp_path / "icrt")
    with pytest.raises(ValueError, match="icrt: a icrt checkpoint cannot start a robossm run"):
        Trainer(_cfg(demo_bags, tmp_path / "x", init_from=str(tmp_path / "icrt")), quiet=True)
