"""The training-only object-position loss (robossm_ros/train/auxiliary.py) and the cache's object positions."""
import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from robossm_ros.models.checkpoint import load_policy
from robossm_ros.train.auxiliary import AUX_FILE, SCALE_M, ObjectPositionHead
from robossm_ros.train.cache import build_cache
from robossm_ros.train.config import TrainConfig
from robossm_ros.train.dataset import ICILDataset, collate
from robossm_ros.train.trainer import Trainer

from tests.train.pose_helpers import SCENES, _poses


def _cfg(bags, out, **kw):
    base = dict(bags=[str(bags)], out=str(out), size="tiny", epochs=2, batch_size=2, prompt_demos=1,
                val_demos=1, lr=1e-3, lr_min=1e-4, max_batches=2, image_size=32,
                cache_dir=str(out.parent / "cache"), aux_objects=0.5)
    return TrainConfig(**{**base, **kw})


def test_the_cache_holds_every_object_s_position_nan_where_a_scene_lacks_it(pose_bags, tmp_path):
    cache = build_cache([pose_bags], tmp_path / "c", 32, quiet=True)
    assert cache.objects == ("basket_1", "butter_1", "ketchup_1", "milk_1")
    for i, e in enumerate(cache.episodes):
        t, d = int(e.task[-1]), e.init_state_index
        want = _poses(SCENES[t], e.length, 10 * t + d)
        got = cache.object_positions(i)
        assert got.shape == (e.length, 4, 3)
        for j, name in enumerate(cache.objects):
            if name in SCENES[t]:
                np.testing.assert_allclose(got[:, j], want.poses[:, SCENES[t].index(name), :3], rtol=1e-6)
            else:
                assert np.isnan(got[:, j]).all()
    ds = ICILDataset(cache, list(range(len(cache.episodes))), 1, objects=True)
    batch = collate([ds[0], ds[3]])
    assert batch["object_pos"].shape[:3] == (*batch["mask"].shape, 4)
    assert torch.isnan(batch["object_pos"][~batch["mask"]]).all()  # padding is "absent"


def test_a_cache_without_poses_has_none_and_aux_training_says_so(demo_bags, tmp_path):
    cache = build_cache([demo_bags], tmp_path / "c", 32, quiet=True)
    assert cache.objects == () and cache.object_positions(0) is None
    with pytest.raises(ValueError, match="records object poses"):
        Trainer(_cfg(demo_bags, tmp_path / "r"), quiet=True)


def test_the_head_s_loss_counts_only_present_objects_and_valid_steps():
    torch.manual_seed(0)
    head = ObjectPositionHead(8, ("a", "b"), np.zeros((2, 3)), weight=2.0)
    h = torch.randn(1, 3, 8)
    target = torch.randn(1, 3, 2, 3) * 0.1
    target[0, :, 1] = float("nan")  # object b absent
    mask = torch.tensor([[True, True, False]])
    loss, m = head(h, {"object_pos": target, "mask": mask})
    pred = head.proj(h).view(1, 3, 2, 3).detach()
    manual = (pred[0, :2, 0] - target[0, :2, 0] / SCALE_M).abs().mean()
    torch.testing.assert_close(loss, 2.0 * manual)
    assert m["aux_l1_cm"] == pytest.approx(float(manual) * SCALE_M * 100)


@pytest.mark.parametrize("encoder", ["end_to_end", "frozen"])
def test_aux_training_resumes_exactly_and_the_checkpoint_serves_without_the_head(pose_bags, tmp_path, encoder):
    kw = dict(encoder=encoder, feature_copies=1)
    Trainer(_cfg(pose_bags, tmp_path / "a", **kw), quiet=True).run()
    t = Trainer(_cfg(pose_bags, tmp_path / "b", **kw), quiet=True)
    t.cfg.epochs = 1
    t.run()
    t2 = Trainer(_cfg(pose_bags, tmp_path / "b", **kw), quiet=True)
    m = t2.run()
    assert np.isfinite(m["aux_l1_cm"]) and m["aux_l1_cm"] > 0
    a, b = load_file(str(tmp_path / "a" / "last" / AUX_FILE)), load_file(str(tmp_path / "b" / "last" / AUX_FILE))
    for k in a:  # the head resumed with the run
        torch.testing.assert_close(b[k], a[k], rtol=0, atol=0, msg=k)
    pa, pb = load_policy(tmp_path / "a" / "last"), load_policy(tmp_path / "b" / "last")
    for k, v in pa.state_dict().items():
        torch.testing.assert_close(pb.state_dict()[k], v, rtol=0, atol=0, msg=k)
    # the aux loss reached the policy: without it the same run ends elsewhere
    Trainer(_cfg(pose_bags, tmp_path / "c", aux_objects=0.0, **kw), quiet=True).run()
    pc = load_policy(tmp_path / "c" / "last")
    assert any(not torch.equal(pc.state_dict()[k], v) for k, v in pa.state_dict().items())
