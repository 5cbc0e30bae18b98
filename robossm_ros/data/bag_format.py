"""What every bag module shares: the message types of a demonstration bag, the error for a path that
cannot be read as one, and what makes a directory a bag.

A demonstration is one rosbag2 bag (MCAP, zstd chunks, metadata.yaml v9) per Episode. The bag modules
are ROS-free: they use ``rosbags`` only, so they run anywhere; the bags are ordinary rosbag2 bags that
``ros2 bag info/play`` and ``mcap``/``mcap-ros2-support`` read. Topics, types and names come from
the wire contract (msg_specs/, see :mod:`robossm_ros.data.contract`).

One job per module: :mod:`~robossm_ros.data.bag_write` (Episode -> bag),
:mod:`~robossm_ros.data.bag_messages` (opening a bag; the one loop over its messages),
:mod:`~robossm_ros.data.bag_metadata` (metadata.yaml: the one loader, what each field may be),
:mod:`~robossm_ros.data.bag_chunks` (compressed chunks: no more than they claim, bounded claims),
:mod:`~robossm_ros.data.bag_integrity` (message counts and checksums),
:mod:`~robossm_ros.data.bag_read` (bag -> Episode: pairing and decoding),
:mod:`~robossm_ros.data.bag_discovery` (finding and reading many bags),
:mod:`~robossm_ros.data.bag_summary` (what ``robossm bags inspect`` prints).
"""
from __future__ import annotations

import errno
import functools
import os
import stat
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


def path_stat(path: Path) -> os.stat_result | None:
    """``os.stat(path)`` (links followed), None if nothing is there (as pathlib's ``exists``: missing, or a
    link that leads nowhere or in a circle).

    Raises:
        BagError: ``path`` (or a directory on the way to it) cannot be read, e.g. permission denied.
    """
    try:
        return os.stat(path)
    except OSError as exc:
        if exc.errno in (errno.ENOENT, errno.ENOTDIR, errno.ELOOP):
            return None
        raise BagError(f"{path}: cannot be read ({exc.strerror or exc})") from None


def check_regular_file(path: Path) -> None:
    """Only regular files are opened as bag storage or metadata: opening a FIFO named ``x.mcap`` blocks
    until something writes to it (a hang), and a device or socket is no bag either.

    Raises:
        BagError: ``path`` is something else than a regular file, or cannot be read.
    """
    st = path_stat(path)
    if st is not None and not stat.S_ISREG(st.st_mode):
        raise BagError(f"{path}: not a regular file (a FIFO, socket or device is never read as a bag)")


def is_bag_dir(path: Path) -> bool:
    """True if ``path`` is a rosbag2 bag directory (has metadata.yaml, a regular file).

    Raises:
        BagError: ``path`` cannot be read (e.g. permission denied), naming it.
    """
    st = path_stat(path)
    if st is None or not stat.S_ISDIR(st.st_mode):
        return False
    try:
        meta = os.stat(path / "metadata.yaml")
    except (FileNotFoundError, NotADirectoryError):
        return False
    except OSError as exc:  # a directory that cannot be listed (chmod 000): a BagError naming it
        raise BagError(f"{path}: directory cannot be read ({exc.strerror or exc})") from None
    return stat.S_ISREG(meta.st_mode)
