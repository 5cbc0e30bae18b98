"""Integrity: truncated, corrupt and tampered bags are reported, never read as a shorter or other demo."""
from __future__ import annotations

import shutil

import numpy as np
import yaml

from robossm_ros.data.bag_integrity import CHECKSUM_KEY
from robossm_ros.data.bag_write import write_episode
from tests.data.bag_helpers import expect_bag_error


def test_truncated_bag(tmp_path, bag):
    for frac in (0.02, 0.5, 0.999):
        b = tmp_path / f"cut{frac}"
        shutil.copytree(bag, b)
        data = (b / "demo_000.mcap").read_bytes()
        (b / "demo_000.mcap").write_bytes(data[: int(len(data) * frac)])
        expect_bag_error(b, "truncated or corrupt")
    empty = tmp_path / "empty"
    shutil.copytree(bag, empty)
    (empty / "demo_000.mcap").write_bytes(b"")
    expect_bag_error(empty, "truncated or corrupt")


def test_corrupt_bytes_are_caught(tmp_path, bag):
    data = (bag / "demo_000.mcap").read_bytes()
    caught = 0
    # flip one byte at each of 20 places in the message data (first ~95 % of the file)
    for k, off in enumerate(np.linspace(2000, int(len(data) * 0.95), 20).astype(int)):
        b = tmp_path / f"c{k}"
        shutil.copytree(bag, b)
        bad = bytearray(data)
        bad[off] ^= 0x5A
        (b / "demo_000.mcap").write_bytes(bytes(bad))
        expect_bag_error(b, "corrupt")
        caught += 1
    assert caught == 20
    b = tmp_path / "meta"
    shutil.copytree(bag, b)
    (b / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed\n")
    expect_bag_error(b, "metadata.yaml")


def test_checksum_mismatch_is_reported(tmp_path, episode):
    """Generated bags carry per-topic CRCs; a mismatch is reported, never silently accepted."""
    b = write_episode(tmp_path / "x", episode)
    meta = (b / "metadata.yaml").read_text()
    assert CHECKSUM_KEY in meta
    info = yaml.safe_load(meta)
    sums = yaml.safe_load(info["rosbag2_bagfile_information"]["custom_data"][CHECKSUM_KEY])
    assert set(sums) == {"/demo_info", "/camera/agentview/image_raw", "/camera/wrist/image_raw",
                         "/joint_states", "/action"}
    tampered = meta.replace(sums["/action"], "00000000")
    (b / "metadata.yaml").write_text(tampered)
    expect_bag_error(b, "'/action': message data fails its CRC32 checksum")


def test_fewer_messages_than_metadata_lists(tmp_path, episode):
    """metadata.yaml is written when a recording closes; a storage file that holds fewer messages
    (a split file replaced, a recording cut short) is reported, not read as a shorter demo."""
    b = write_episode(tmp_path / "x", episode)
    doc = yaml.safe_load((b / "metadata.yaml").read_text())
    for t in doc["rosbag2_bagfile_information"]["topics_with_message_count"]:
        if t["topic_metadata"]["name"] == "/joint_states":
            t["message_count"] = 31
    (b / "metadata.yaml").write_text(yaml.safe_dump(doc))
    expect_bag_error(b, "'/joint_states': metadata.yaml lists 31 messages but the storage file holds 30")

