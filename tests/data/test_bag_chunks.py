"""Compressed MCAP chunks decompress to no more than they claim, and claim at most MAX_EXPANSION x."""
from __future__ import annotations

import time
import tracemalloc
from pathlib import Path
from unittest import mock

import lz4.frame
import numpy as np
import pytest
from rosbags.rosbag2 import Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode, StoragePlugin

from robossm_ros.data import bag_chunks, bag_write
from robossm_ros.data.bag_chunks import MAX_EXPANSION, SMALL_BYTES, decompress_chunk, zstd
from robossm_ros.data.bag_format import BagError, typestore
from robossm_ros.data.bag_read import read_episode
from robossm_ros.data.bag_summary import summarize_bag
from robossm_ros.data.cli import synthetic_episode
from tests.data.bomb_helpers import lying_chunk_bag, rle_frames


def test_a_chunk_that_expands_past_its_claim_is_refused_without_the_memory(tmp_path):
    bag = lying_chunk_bag(tmp_path / "bomb")
    assert sum(p.stat().st_size for p in bag.iterdir()) < 100_000
    tracemalloc.start()
    t0 = time.perf_counter()
    try:
        for read in (summarize_bag, read_episode):
            with pytest.raises(BagError, match="decompresses to more than the [0-9]+ bytes its header claims"):
                read(bag)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 50e6 and time.perf_counter() - t0 < 5, (peak, time.perf_counter() - t0)  # was 870 MB


def test_decompress_chunk_matches_the_plain_decompressors():
    data = np.random.default_rng(0).integers(0, 4, 300_000, dtype=np.uint8).tobytes()
    z = zstd.compress(data)
    assert decompress_chunk("zstd", z, len(data)) == data
    assert decompress_chunk("zstd", z + zstd.compress(b"tail"), len(data) + 4) == data + b"tail"  # two frames
    assert decompress_chunk("lz4", lz4.frame.compress(data), len(data)) == data
    assert len(decompress_chunk("zstd", z[: len(z) // 2], len(data))) < len(data)  # cut short: rosbags says so
    with pytest.raises(ValueError, match="more than the 1000 bytes its header claims"):
        decompress_chunk("lz4", lz4.frame.compress(data), 1000)


def test_a_claim_beyond_the_rule_is_refused_before_decompressing():
    bomb = rle_frames(1 << 30)  # 32 kB standing for 1 GiB: nothing is decompressed
    tracemalloc.start()
    try:
        with pytest.raises(ValueError, match=f"more than {MAX_EXPANSION}x and {SMALL_BYTES} bytes"):
            decompress_chunk("zstd", bomb, 1 << 30)
        assert tracemalloc.get_traced_memory()[1] < 10e6
    finally:
        tracemalloc.stop()
    small = rle_frames(8 << 20)  # 32768x, but under SMALL_BYTES (a chunk of blank frames): read
    assert decompress_chunk("zstd", small, 8 << 20) == bytes(8 << 20)


def _blank_frames_bag(path: Path, frames: int, side: int) -> Path:
    """``frames`` all-black side x side rgb8 images, zstd chunks (each frame over 1 MiB is a chunk)."""
    store = typestore()
    image = store.types["sensor_msgs/msg/Image"]
    header = store.types["std_msgs/msg/Header"](stamp=store.types["builtin_interfaces/msg/Time"](sec=0, nanosec=0),
                                                frame_id="")
    w = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    w.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    with w:
        c = w.add_connection("/camera/agentview/image_raw", "sensor_msgs/msg/Image", typestore=store)
        for i in range(frames):
            msg = image(header=header, height=side, width=side, encoding="rgb8", is_bigendian=0, step=3 * side,
                        data=np.zeros(3 * side * side, dtype=np.uint8))
            w.write(c, i + 1, store.serialize_cdr(msg, "sensor_msgs/msg/Image"))
    return path


def test_a_bag_claiming_more_than_the_rule_of_its_bytes_is_refused_when_opened(tmp_path):
    """Ten black 1024 px frames (31 MB from ~15 kB; each chunk within the rule alone): read as they are, refused
    once SMALL_BYTES is below what they claim (the rule at a size a test can write)."""
    bag = _blank_frames_bag(tmp_path / "blank_1024", 10, 1024)
    assert summarize_bag(bag).message_count == 10
    with mock.patch.object(bag_chunks, "SMALL_BYTES", 16 << 20):
        with pytest.raises(BagError, match=f"{bag}: its MCAP chunks claim [0-9]+ bytes decompressed from [0-9]+ "
                                           f"bytes on disk: more than {MAX_EXPANSION}x"):
            summarize_bag(bag)
        demo = bag_write.write_episode(tmp_path / "demo", synthetic_episode(steps=8, image_size=32, seed=3))
        assert summarize_bag(demo).message_count == 33  # a demo of rendered-like images: far within the rule
