"""What every bag module shares: the message types of a demonstration bag, the error for a path that
cannot be read as one, and what makes a directory a bag.

A demonstration is one rosbag2 bag (MCAP, zstd chunks, metadata.yaml v9) per Episode. The bag modules
are ROS-free: they use ``rosbags`` only, so they run anywhere; the bags are ordinary rosbag2 bags that
``ros2 bag info/play`` and ``mcap``/``mcap-ros2-support`` read. Topics, types and names come from
the wire contract (msg_specs/, see :mod:`robossm_ros.data.contract`).

One job per module: :mod:`~robossm_ros.data.bag_write` (Episode -> bag),
:mod:`~robossm_ros.data.bag_messages` (opening a bag; the one loop over its messages),
:mod:`~robossm_ros.data.bag_integrity` (message counts and checksums),
:mod:`~robossm_ros.data.bag_read` (bag -> Episode: pairing and decoding),
:mod:`~robossm_ros.data.bag_discovery` (finding and reading many bags),
:mod:`~robossm_ros.data.bag_summary` (what ``robossm bags inspect`` prints).
"""
from __future__ import annotations

import functools
from pathlib import Path

from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from robossm_ros.data.contract import OBJECT_POSES_TYPE, load_contract


class BagError(ValueError):
    """A bag that cannot be read as a demonstration; the message names the file and the problem."""


@functools.lru_cache(maxsize=None)
def typestore():
    """The rosbags typestore: ROS 2 Jazzy's standard types (tf2_msgs/TFMessage included) plus the
    contract's DemoInfo."""
    contract = load_contract()
    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(get_types_from_msg(contract.demo_info_msgdef, contract.demo_info_type))
    if OBJECT_POSES_TYPE not in store.types:  # built in; register the standard definitions if a store lacks it
        store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", OBJECT_POSES_TYPE))
    return store


def is_bag_dir(path: Path) -> bool:
    """True if ``path`` is a rosbag2 bag directory (has metadata.yaml)."""
    return path.is_dir() and (path / "metadata.yaml").is_file()
