"""The summary `robossm bags inspect` prints, from the index."""
from __future__ import annotations

from robossm_ros.data.bag_summary import summarize_bag


def test_summary_from_index(bag, episode):
    s = summarize_bag(bag)
    assert s.storage == "mcap" and s.compression == "zstd chunks"
    assert s.message_count == 4 * len(episode) + 1
    assert s.duration_ns == episode.stamps_ns[-1] - episode.stamps_ns[0]
    assert s.info == episode.info
    assert ("/camera/wrist/image_raw", "sensor_msgs/msg/Image", len(episode)) in s.topics

