"""The raw message loop: what a player republishes, checked like an Episode read."""
from __future__ import annotations

import numpy as np
import pytest
import yaml

from robossm_ros.data.bag_format import BagError, typestore
from robossm_ros.data.bag_integrity import CHECKSUM_KEY
from robossm_ros.data.bag_messages import read_raw_messages
from robossm_ros.data.bag_write import write_episode
from tests.data.bag_helpers import demo_streams, write_raw_bag


def test_raw_messages_for_players(tmp_path, episode, bag):
    """read_raw_messages: the undecoded CDR bytes a player republishes, in log order, checked like
    read_episode (missing topic, checksum) but never decoded."""
    loc, msgs = read_raw_messages(bag)
    assert loc == bag
    T = len(episode)
    roles = [r for _, r, _ in msgs]
    assert {r: roles.count(r) for r in set(roles)} == {r: T for r in
                                                      ("agentview_image", "wrist_image", "joint_states", "action")}
    assert [t for t, _, _ in msgs] == sorted(t for t, _, _ in msgs)
    store = typestore()
    first_action = next(raw for _, r, raw in msgs if r == "action")
    assert np.array_equal(store.deserialize_cdr(first_action, "sensor_msgs/msg/JointState").position,
                          episode.actions[0])
    _, only = read_raw_messages(bag, roles=["action"])
    assert len(only) == T and {r for _, r, _ in only} == {"action"}
    # the checks of read_episode hold here too
    b = write_raw_bag(tmp_path / "nowrist", demo_streams(episode, drop="wrist_image"))
    with pytest.raises(BagError, match=r"missing topic '/camera/wrist/image_raw' \(wrist_image\).*--topic"):
        read_raw_messages(b, hint="Use --topic.")
    b = write_episode(tmp_path / "x", episode)
    meta = (b / "metadata.yaml").read_text()
    sums = yaml.safe_load(yaml.safe_load(meta)["rosbag2_bagfile_information"]["custom_data"][CHECKSUM_KEY])
    (b / "metadata.yaml").write_text(meta.replace(sums["/joint_states"], "00000000"))
    with pytest.raises(BagError, match="'/joint_states': message data fails its CRC32"):
        read_raw_messages(b)

