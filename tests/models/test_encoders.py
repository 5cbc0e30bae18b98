"""The camera CNN: memory layout choices never change its output."""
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
