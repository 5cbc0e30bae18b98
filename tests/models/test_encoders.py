"""The camera CNN: memory layout choices never change its output."""
import pytest
import torch


def test_large_no_grad_batches_run_channels_last_with_the_same_result():
    from robossm_ros.models.encoders import CHANNELS_LAST_MIN_BATCH, CameraCNN

    torch.manual_seed(0)
    cnn = CameraCNN(8, 16).double()
    x = torch.randint(0, 256, (CHANNELS_LAST_MIN_BATCH + 3, 32, 32, 3), dtype=torch.uint8)
    with torch.no_grad():
        big = cnn(x)  # channels-last path
        small = torch.cat([cnn(x[i:i + 1]) for i in range(len(x))])  # NCHW path, one frame at a time
    torch.testing.assert_close(big, small, rtol=1e-10, atol=1e-12)
    assert torch.allclose(cnn(x), big)  # with gradients: NCHW, same values


def test_the_spatial_softmax_returns_each_map_s_peak_position():
    from robossm_ros.models.encoders import SpatialSoftmax

    ss = SpatialSoftmax(2, 2).double()
    with torch.no_grad():  # keypoint k reads channel k alone
        ss.maps.weight.zero_()
        ss.maps.bias.zero_()
        ss.maps.weight[0, 0] = ss.maps.weight[1, 1] = 1.0
    x = torch.zeros(1, 2, 5, 9, dtype=torch.float64)
    x[0, 0, 1, 6] = x[0, 1, 4, 0] = 60.0  # sharp peaks: row 1 col 6, row 4 col 0
    out = ss(x)[0]
    torch.testing.assert_close(out, torch.tensor([-1 + 2 * 6 / 8, -1.0, -1 + 2 * 1 / 4, 1.0], dtype=torch.float64))


def test_keypoints_add_to_the_grid_features_and_zero_keeps_the_paper_s_weights():
    from robossm_ros.models.encoders import CameraCNN

    plain, with_points = CameraCNN(4, 16), CameraCNN(4, 16, keypoints=8)
    assert set(plain.state_dict()) == {k for k in with_points.state_dict() if not k.startswith("keypoints.")}
    assert with_points.proj.in_features == plain.proj.in_features + 16
    x = torch.randint(0, 256, (3, 64, 64, 3), dtype=torch.uint8)
    assert with_points(x).shape == plain(x).shape == (3, 16)
    x2 = x.clone()
    x2[:, :8, :8] = 0  # a change in one corner moves the keypoints' expectation, so the output
    assert not torch.equal(with_points(x), with_points(x2))


def test_a_checkpoint_config_from_before_keypoints_reads_as_none():
    from robossm_ros.models import RoboSSMConfig

    d = RoboSSMConfig.from_name("tiny").to_dict()
    del d["encoder"]["keypoints"]
    assert RoboSSMConfig.from_dict(d).encoder.keypoints == 0
    d["encoder"]["keypoints"] = -1
    with pytest.raises(ValueError, match="keypoints"):
        RoboSSMConfig.from_dict(d)
