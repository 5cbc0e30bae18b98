"""A robot's camera frames -> the checkpoint's images, and its joint names -> the proprio order (no DDS).

Encodings (rgb8, bgr8, rgba8, bgra8, padded rows, anything else named), crop boxes (centred for any
aspect ratio, explicit, outside the frame), resizing (exact for integer factors with `area`), JPEG and
PNG through sensor_msgs/CompressedImage, and the proprio_joint_names mapping.
"""
import io

import numpy as np
import pytest
from PIL import Image as PILImage
from sensor_msgs.msg import CompressedImage, Image, JointState

from robossm_ros.nodes import convert
from robossm_ros.nodes.camera import CameraFit, FrameError, UnsupportedEncoding, centre_box, check_crop_box
from robossm_ros.nodes.convert import ConversionError, UnsupportedEncodingError


def small_frame(size=48, seed=0):
    """A demo-like frame (smooth gradient, a blob, noise), as the bags hold."""
    from robossm_ros.data.cli import synthetic_episode

    return synthetic_episode(steps=1, image_size=size, seed=seed).agentview[0]


def robot_frame(small, hw=(720, 1280), seed=1):
    """``small`` upscaled by an integer factor (nearest) into the centred square of an ``hw`` frame, with
    unrelated content around it (which the centred crop must cut away)."""
    h, w = hw
    k = h // small.shape[0]
    assert k * small.shape[0] == h
    big = np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)
    x0 = (w - h) // 2
    big[:, x0: x0 + h] = np.repeat(np.repeat(small, k, 0), k, 1)
    return big


def raw_msg(rgb, encoding, pad=0):
    """An Image message holding ``rgb`` in ``encoding`` (rows padded by ``pad`` bytes)."""
    order = {"rgb8": [0, 1, 2], "bgr8": [2, 1, 0], "rgba8": [0, 1, 2, 3], "bgra8": [2, 1, 0, 3]}[encoding]
    px = np.concatenate([rgb, np.full(rgb.shape[:2] + (1,), 255, np.uint8)], axis=2)[:, :, order]
    h, w, c = px.shape
    rows = np.concatenate([px.reshape(h, w * c), np.zeros((h, pad), np.uint8)], axis=1)
    return Image(height=h, width=w, encoding=encoding, step=w * c + pad, data=rows.tobytes())


def compressed_msg(rgb, fmt="jpeg", quality=95):
    buf = io.BytesIO()
    PILImage.fromarray(rgb).save(buf, fmt.upper(), **({"quality": quality} if fmt == "jpeg" else {}))
    return CompressedImage(format=f"rgb8; {fmt} compressed rgb8", data=buf.getvalue())


@pytest.mark.parametrize("encoding", ["rgb8", "bgr8", "rgba8", "bgra8"])
def test_every_encoding_of_a_1280x720_frame_gives_the_checkpoint_image_exactly(encoding):
    small = small_frame()
    fit = CameraFit((48, 48))
    out = convert.camera_msg_to_array(raw_msg(robot_frame(small), encoding, pad=8), "cam", fit)
    assert out.dtype == np.uint8 and out.shape == (48, 48, 3) and out.flags.writeable
    assert np.array_equal(out, small)  # integer factor (15) + area: exact


@pytest.mark.parametrize("hw", [(480, 640), (720, 1280), (1280, 720), (96, 96)])
def test_frames_of_any_size_and_aspect_are_centre_cropped(hw):
    h, w = hw
    side = min(h, w)
    small = small_frame(48)
    big = np.random.default_rng(2).integers(0, 256, (h, w, 3), dtype=np.uint8)
    y0, x0 = (h - side) // 2, (w - side) // 2
    k = side // 48
    big[y0: y0 + side, x0: x0 + side] = np.repeat(np.repeat(small, k, 0), k, 1)[:side, :side]
    assert centre_box(h, w, (48, 48)) == (x0, y0, side, side)
    out = CameraFit((48, 48)).fit(big)
    if side % 48 == 0:
        assert np.array_equal(out, small)
    else:  # 1280x720 portrait: 720 / 48 = 15 as well; others: close
        assert np.abs(out.astype(int) - small).mean() < 8


def test_non_square_checkpoint_crops_to_its_aspect():
    assert centre_box(720, 1280, (48, 64)) == (160, 0, 960, 720)  # 4:3 out of 16:9
    assert centre_box(480, 640, (32, 64)) == (0, 80, 640, 320)  # 2:1 (H 32, W 64)
    assert centre_box(480, 640, (64, 32)) == (200, 0, 240, 480)  # 1:2


def test_explicit_crop_box_and_interpolations():
    small = small_frame()
    big = robot_frame(small)
    fit = CameraFit((48, 48), crop_box=check_crop_box([280, 0, 720, 720]), interpolation="nearest")
    assert np.array_equal(fit.fit(big), small)  # nearest of a nearest upscale: exact too
    for interp in ("bilinear", "bicubic", "lanczos"):
        out = CameraFit((48, 48), interpolation=interp).fit(big)
        assert out.shape == (48, 48, 3) and np.abs(out.astype(int) - small).mean() < 10
    with pytest.raises(FrameError, match=r"crop_box \[1000, 0, 720, 720\] .* does not fit in a 1280x720"):
        CameraFit((48, 48), crop_box=(1000, 0, 720, 720)).fit(big)
    with pytest.raises(ValueError, match="interpolation must be one of"):
        CameraFit((48, 48), interpolation="cubic")
    assert check_crop_box([0, 0, 0, 0]) is None
    for bad in ([1, 2, 3], [0, 0, 10, 0], [-1, 0, 5, 5], [0.5, 0, 5, 5]):
        with pytest.raises(ValueError, match="crop_box"):
            check_crop_box(bad)


def test_jpeg_and_png_compressed_images():
    small = small_frame()
    big = robot_frame(small)
    fit = CameraFit((48, 48))
    png = convert.camera_msg_to_array(compressed_msg(big, "png"), "cam/compressed", fit)
    assert np.array_equal(png, small)  # lossless
    jpeg = convert.camera_msg_to_array(compressed_msg(big, "jpeg", 95), "cam/compressed", fit)
    err = np.abs(jpeg.astype(int) - small)
    assert jpeg.shape == (48, 48, 3) and err.mean() < 3 and err.max() < 40, (err.mean(), err.max())
    # a JPEG of the checkpoint's own size decodes without DCT scaling
    assert np.abs(fit.from_compressed(compressed_msg(small, "jpeg", 95).data).astype(int) - small).mean() < 3


def test_unsupported_and_broken_frames_name_what_is_wrong():
    fit = CameraFit((48, 48))
    msg = raw_msg(small_frame(), "rgb8")
    for enc in ("mono16", "yuv422", "32FC1"):
        msg.encoding = enc
        with pytest.raises(UnsupportedEncodingError, match=rf"cam/x: encoding '{enc}' is not supported: use one "
                                                           r"of rgb8, bgr8, rgba8, bgra8"):
            convert.camera_msg_to_array(msg, "cam/x", fit)
    msg = raw_msg(small_frame(), "bgr8")
    msg.data = bytes(7)
    with pytest.raises(ConversionError, match=r"cam/x: field 'data' must hold step\*height = 6912 bytes, got 7"):
        convert.camera_msg_to_array(msg, "cam/x", fit)
    msg = raw_msg(small_frame(), "rgba8")
    msg.step = 100
    with pytest.raises(ConversionError, match=r"field 'step' must be >= 4\*width = 192 for rgba8"):
        convert.camera_msg_to_array(msg, "cam/x", fit)
    with pytest.raises(UnsupportedEncodingError, match=r"format 'compressedDepth': the data is neither JPEG nor PNG"):
        convert.camera_msg_to_array(CompressedImage(format="compressedDepth", data=b"\x00" * 64), "c", fit)
    jpeg = compressed_msg(small_frame())
    jpeg.data = bytes(jpeg.data)[:40]
    with pytest.raises(ConversionError, match="jpeg data does not decode"):
        convert.camera_msg_to_array(jpeg, "c", fit)
    with pytest.raises(UnsupportedEncoding):
        fit.from_raw(b"", 1, 1, 3, "mono8")


# ------------------------------------------------------------------------------------------ joints
PANDA = [f"panda_joint{i}" for i in range(1, 8)] + ["panda_finger_joint1", "panda_finger_joint2"]


def test_renamed_joints_in_any_order_with_extra_joints():
    names = convert.proprio_joint_names(PANDA)
    vals = np.arange(9, dtype=np.float64) * 0.1
    order = [4, 8, 0, 2, 7, 1, 6, 3, 5]
    msg = JointState(name=["head_pan"] + [PANDA[i] for i in order] + ["base_x"],
                     position=[9.0] + [vals[i] for i in order] + [-9.0])
    jp, gr = convert.joint_state_to_arrays(msg, "joint_states", names)
    assert np.array_equal(jp, vals[:7]) and np.array_equal(gr, vals[7:])
    assert convert.proprio_joint_names([]) == convert.wire_contract().joint_names  # the checkpoint's own


def test_missing_joints_are_all_named():
    with pytest.raises(ValueError, match=r"no robot joint given for the checkpoint's \['robot0_finger_joint1', "
                                         r"'robot0_finger_joint2'\]"):
        convert.proprio_joint_names(PANDA[:7])
    with pytest.raises(ValueError, match=r"no robot joint given for the checkpoint's \['robot0_joint3'\]"):
        convert.proprio_joint_names(PANDA[:2] + [""] + PANDA[3:])
    with pytest.raises(ValueError, match=r"\['panda_joint2'\] given twice"):
        convert.proprio_joint_names(PANDA[:2] + ["panda_joint2"] + PANDA[3:])
    with pytest.raises(ValueError, match=r"1 name\(s\) too many: \['extra'\]"):
        convert.proprio_joint_names(PANDA + ["extra"])
    names = convert.proprio_joint_names(PANDA)
    msg = JointState(name=[n for n in PANDA if n not in ("panda_joint3", "panda_finger_joint2")], position=[0.0] * 7)
    with pytest.raises(ConversionError, match=r"joint_states: field 'name' lacks \['panda_joint3', "
                                              r"'panda_finger_joint2'\]"):
        convert.joint_state_to_arrays(msg, "joint_states", names)


def test_a_compressed_frame_whose_header_claims_a_huge_image_is_one_frame_error():
    """A 69-byte PNG whose header says 20000 x 10000: Pillow's own decompression-bomb check fires first,
    and must become the node's one-line frame error (it used to escape and kill the node)."""
    import struct
    import zlib

    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))

    png = (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", 20000, 10000, 8, 2, 0, 0, 0))
           + chunk(b"IDAT", zlib.compress(b"")) + chunk(b"IEND", b""))
    with pytest.raises(ConversionError, match=r"cam/c: .*png frame larger than"):
        convert.camera_msg_to_array(CompressedImage(format="png", data=png), "cam/c", CameraFit((48, 48)))
