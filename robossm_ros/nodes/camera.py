"""A robot's camera frames -> the checkpoint's images (ROS-free: numpy + Pillow; unit-tested).

A real camera is rarely what the checkpoint was trained on: 640x480 or 1280x720, bgr8 or JPEG. Every
frame goes through two steps here, in :class:`CameraFit`:

1. decode: raw pixels in rgb8, bgr8, rgba8 or bgra8 (:meth:`CameraFit.from_raw`; any other encoding is
   :class:`UnsupportedEncoding`, naming it), or a JPEG / PNG byte string (:meth:`CameraFit.from_compressed`,
   decoded with Pillow, the format told by the bytes themselves);
2. fit: crop to the checkpoint's aspect ratio (the largest centred box by default, or an explicit
   ``crop_box`` [x, y, w, h] in source pixels) and resize to the checkpoint's image size with the chosen
   interpolation (``area`` by default: Pillow's box filter, the mean over each output pixel's footprint,
   exact for integer factors; ``bilinear``/``bicubic``/``lanczos`` are Pillow's antialiased filters).

Raw frames are cropped before any copy (a view into the message buffer), and the channel swap of a BGR
camera is done on the small image after resizing (resizing never mixes channels, so the two commute).
A JPEG is decoded with libjpeg's DCT scaling (Pillow's ``draft``) at the smallest scale that still
leaves at least :data:`JPEG_OVERSAMPLE` source pixels per output pixel along each side of the crop (a
1280x720 JPEG for a 64 px checkpoint decodes at half size), which costs about a third of a full decode
and changes the result by less than JPEG's own quantisation does.
"""
from __future__ import annotations

import io
import math
from dataclasses import dataclass

import numpy as np

RAW_ENCODINGS = {"rgb8": (3, False), "bgr8": (3, True), "rgba8": (4, False), "bgra8": (4, True)}
"""Supported sensor_msgs/Image encodings: channels per pixel, and whether the colour order is BGR."""
INTERPOLATIONS = ("area", "bilinear", "bicubic", "lanczos", "nearest")
COMPRESSED_FORMATS = ("jpeg", "png")
JPEG_OVERSAMPLE = 4
MAX_PIXELS = 8192 * 8192
"""A frame larger than this is refused before decoding (a compressed image can claim any size)."""

_JPEG_MAGIC = b"\xff\xd8\xff"
_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


class FrameError(ValueError):
    """A frame that cannot be turned into the checkpoint's image (the message says which field and why)."""


class UnsupportedEncoding(FrameError):
    """A raw encoding or compressed format this node does not decode (the message names it)."""


def _resample(name: str):
    from PIL import Image

    r = Image.Resampling
    return {"area": r.BOX, "bilinear": r.BILINEAR, "bicubic": r.BICUBIC, "lanczos": r.LANCZOS,
            "nearest": r.NEAREST}[name]


def centre_box(height: int, width: int, out_hw: tuple[int, int]) -> tuple[int, int, int, int]:
    """The largest box with the aspect ratio of ``out_hw`` centred in a ``height`` x ``width`` frame.

    Returns:
        (x, y, w, h) in source pixels.
    """
    oh, ow = out_hw
    if width * oh > height * ow:  # wider than the target: crop the sides
        bw, bh = max(1, round(height * ow / oh)), height
    else:  # taller (or equal): crop top and bottom
        bw, bh = width, max(1, round(width * oh / ow))
    return (width - bw) // 2, (height - bh) // 2, bw, bh


def check_crop_box(crop_box) -> tuple[int, int, int, int] | None:
    """``crop_box`` as given by the parameter: [x, y, w, h], or w = h = 0 for the centred default (None).

    Raises:
        ValueError: not four integers, negative, or only one of w, h given.
    """
    box = list(crop_box) if crop_box is not None else [0, 0, 0, 0]
    if len(box) != 4 or not all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in box):
        raise ValueError(f"crop_box must be 4 integers [x, y, width, height] (or [0, 0, 0, 0]: the largest "
                         f"centred box with the checkpoint's aspect ratio), got {crop_box!r}")
    x, y, w, h = (int(v) for v in box)
    if min(x, y, w, h) < 0 or (w == 0) != (h == 0):
        raise ValueError(f"crop_box [x, y, width, height] must be >= 0 with both or neither of width, height "
                         f"0 (0: centred), got {box}")
    return None if w == 0 else (x, y, w, h)


@dataclass
class CameraFit:
    """Decode and fit one camera's frames to ``out_hw`` (see the module docstring).

    Args:
        out_hw: the checkpoint's (H, W).
        crop_box: (x, y, w, h) in source pixels, or None: the largest centred box with the aspect ratio
            of ``out_hw``, recomputed for each frame size.
        interpolation: one of :data:`INTERPOLATIONS`.
    """

    out_hw: tuple[int, int]
    crop_box: tuple[int, int, int, int] | None = None
    interpolation: str = "area"

    def __post_init__(self):
        if self.interpolation not in INTERPOLATIONS:
            raise ValueError(f"interpolation must be one of {INTERPOLATIONS}, got {self.interpolation!r}")
        self.out_hw = (int(self.out_hw[0]), int(self.out_hw[1]))
        self._resample = _resample(self.interpolation)

    def box_for(self, height: int, width: int) -> tuple[int, int, int, int]:
        """The crop (x, y, w, h) applied to a ``height`` x ``width`` frame.

        Raises:
            FrameError: the configured crop box does not fit in the frame.
        """
        if self.crop_box is None:
            return centre_box(height, width, self.out_hw)
        x, y, w, h = self.crop_box
        if x + w > width or y + h > height:
            raise FrameError(f"crop_box [{x}, {y}, {w}, {h}] (x, y, width, height) does not fit in a "
                             f"{width}x{height} (WxH) frame")
        return self.crop_box

    # ------------------------------------------------------------------------------------ raw
    def from_raw(self, data, height: int, width: int, step: int, encoding: str) -> np.ndarray:
        """Raw sensor_msgs/Image fields -> (H, W, 3) uint8 RGB at ``out_hw`` (a new array).

        Raises:
            UnsupportedEncoding: ``encoding`` is not in :data:`RAW_ENCODINGS`;
            FrameError: sizes, step or data length inconsistent; the crop box does not fit.
        """
        if encoding not in RAW_ENCODINGS:
            raise UnsupportedEncoding(f"encoding {encoding!r} is not supported: use one of "
                                      f"{', '.join(RAW_ENCODINGS)} (or a JPEG/PNG sensor_msgs/CompressedImage "
                                      f"with transport compressed)")
        channels, bgr = RAW_ENCODINGS[encoding]
        h, w, step = int(height), int(width), int(step)
        if h <= 0 or w <= 0:
            raise FrameError(f"fields 'height'/'width' must be > 0, got {h}x{w}")
        if h * w > MAX_PIXELS:
            raise FrameError(f"a {w}x{h} frame is larger than {MAX_PIXELS} pixels")
        if step < channels * w:
            raise FrameError(f"field 'step' must be >= {channels}*width = {channels * w} for {encoding}, got {step}")
        buf = np.frombuffer(data, dtype=np.uint8)
        if buf.size != step * h:
            raise FrameError(f"field 'data' must hold step*height = {step * h} bytes, got {buf.size}")
        x, y, bw, bh = self.box_for(h, w)
        pixels = buf.reshape(h, step)[:, : channels * w].reshape(h, w, channels)
        crop = pixels[y: y + bh, x: x + bw, :3]  # a view: nothing copied yet
        out = self._resize_array(crop)
        return np.ascontiguousarray(out[:, :, ::-1]) if bgr else out

    def fit(self, rgb: np.ndarray) -> np.ndarray:
        """An (H, W, 3) uint8 array -> cropped and resized to ``out_hw`` (a new array)."""
        h, w = rgb.shape[:2]
        x, y, bw, bh = self.box_for(h, w)
        return self._resize_array(rgb[y: y + bh, x: x + bw, :3])

    def _resize_array(self, crop: np.ndarray) -> np.ndarray:
        oh, ow = self.out_hw
        if crop.shape[:2] == (oh, ow):
            return np.array(crop, dtype=np.uint8, order="C")
        from PIL import Image

        im = Image.fromarray(np.ascontiguousarray(crop), "RGB")
        return np.array(im.resize((ow, oh), self._resample))  # a writable copy (the policy gets it)

    # ------------------------------------------------------------------------------------ compressed
    def from_compressed(self, data, fmt: str = "") -> np.ndarray:
        """A JPEG or PNG byte string (sensor_msgs/CompressedImage ``data``) -> (H, W, 3) uint8 RGB at ``out_hw``.

        The format is told by the bytes (JPEG and PNG signatures); ``fmt`` (the message's ``format``
        field, e.g. ``"rgb8; jpeg compressed bgr8"``) only goes into error messages.

        Raises:
            UnsupportedEncoding: neither JPEG nor PNG (e.g. compressedDepth, theora);
            FrameError: the data does not decode, or the crop box does not fit.
        """
        from PIL import Image, UnidentifiedImageError

        raw = memoryview(data).cast("B") if not isinstance(data, (bytes, bytearray)) else data
        head = bytes(raw[:8])
        if head.startswith(_JPEG_MAGIC):
            kind = "jpeg"
        elif head.startswith(_PNG_MAGIC):
            kind = "png"
        else:
            raise UnsupportedEncoding(f"format {fmt!r}: the data is neither JPEG nor PNG (first bytes "
                                      f"{head[:4].hex()}); supported: {', '.join(COMPRESSED_FORMATS)}")
        try:
            im = Image.open(io.BytesIO(raw))
            w, h = im.size
            if w * h > MAX_PIXELS:
                raise FrameError(f"a {w}x{h} {kind} frame is larger than {MAX_PIXELS} pixels")
            x, y, bw, bh = self.box_for(h, w)
            if kind == "jpeg":
                oh, ow = self.out_hw
                k = min(1.0, JPEG_OVERSAMPLE * max(oh / bh, ow / bw))
                im.draft("RGB", (math.ceil(w * k), math.ceil(h * k)))  # DCT scaling: 1, 1/2, 1/4 or 1/8
            if im.mode != "RGB":
                im = im.convert("RGB")
            sx, sy = w / im.size[0], h / im.size[1]
            out = im.resize((self.out_hw[1], self.out_hw[0]), self._resample,
                            box=(x / sx, y / sy, (x + bw) / sx, (y + bh) / sy))
            return np.array(out)
        except FrameError:
            raise
        except Image.DecompressionBombError as exc:  # the header claims far more pixels than any camera has
            raise FrameError(f"format {fmt!r}: a {kind} frame larger than {MAX_PIXELS} pixels ({exc})") from None
        except (UnidentifiedImageError, OSError, ValueError, SyntaxError) as exc:
            raise FrameError(f"format {fmt!r}: {kind} data does not decode ({type(exc).__name__}: {exc})") from exc
