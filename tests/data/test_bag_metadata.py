"""metadata.yaml's one loader: no anchors or aliases, each rosbag2 field of its type, the checksums record."""
from __future__ import annotations

import re
import time
from pathlib import Path

import pytest
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import Writer
from rosbags.rosbag2.enums import StoragePlugin

from robossm_ros.data.bag_format import BagError, typestore
from robossm_ros.data.bag_integrity import CHECKSUM_KEY
from robossm_ros.data.bag_metadata import load_metadata
from robossm_ros.data.bag_read import generation_of, read_episode
from robossm_ros.data.bag_summary import summarize_bag
from robossm_ros.data.bag_write import GENERATION_KEY
from robossm_ros.resources import share_dir
from tests.data.bomb_helpers import alias_bomb


def edit(bag: Path, old: str, new: str, count: int = 1) -> Path:
    text = (bag / "metadata.yaml").read_text()
    assert text.count(old) >= count, (old, text)
    (bag / "metadata.yaml").write_text(text.replace(old, new, count))
    return bag


def refused(bag: Path) -> str:
    with pytest.raises(BagError) as exc:
        load_metadata(bag)
    msg = str(exc.value)
    assert msg.startswith(f"{bag / 'metadata.yaml'}: ") and "\n" not in msg, msg
    return msg


def test_the_bags_this_package_writes_and_ships_load(bag):
    info = load_metadata(bag)
    assert info["version"] == 9 and isinstance(info["custom_data"][CHECKSUM_KEY], str)
    shipped = sorted(share_dir("bags").rglob("metadata.yaml"))
    assert shipped
    for meta in shipped:
        load_metadata(meta.parent)


def test_a_version_8_bag_with_qos_as_yaml_text_and_null_custom_data_loads(tmp_path):
    store = typestore()
    t = QosTime(1, 2)
    qos = Qos(QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL, t, t,
              QosLiveliness.AUTOMATIC, t, False)
    with Writer(tmp_path / "v8", version=8, storage_plugin=StoragePlugin.MCAP) as w:
        c = w.add_connection("/x", "std_msgs/msg/String", typestore=store, offered_qos_profiles=[qos])
        w.write(c, 1, store.serialize_cdr(store.types["std_msgs/msg/String"](data="a"), "std_msgs/msg/String"))
    info = load_metadata(tmp_path / "v8")
    assert info["custom_data"] is None
    assert isinstance(info["topics_with_message_count"][0]["topic_metadata"]["offered_qos_profiles"], str)
    edit(tmp_path / "v8", "depth: 1", "depth: &d 1")  # the YAML text inside: the same loader, the same refusal
    msg = refused(tmp_path / "v8")
    assert "field 'topics_with_message_count[0].topic_metadata.offered_qos_profiles' must be YAML text" in msg
    assert "YAML anchor &d" in msg


@pytest.mark.parametrize("levels", [7, 9])
def test_an_alias_bomb_in_custom_data_is_refused_naming_the_field(bag, levels):
    edit(bag, "  custom_data:\n", "  custom_data:\n" + alias_bomb(levels, "    "))
    t0 = time.perf_counter()
    msg = refused(bag)
    assert time.perf_counter() - t0 < 1.0
    assert "field 'rosbag2_bagfile_information.custom_data.lol0' (line 5): YAML anchor &a0" in msg, msg


@pytest.mark.parametrize("old,new,says", [
    ("    robossm_ros.format: demo-bag-1\n", "    robossm_ros.format: 1\n",
     "field 'custom_data.robossm_ros.format' must be a string, got int 1"),
    ("    robossm_ros.format: demo-bag-1\n", "    robossm_ros.format: [a, b]\n",
     "field 'custom_data.robossm_ros.format' must be a string, got list ['a', 'b']"),
    ("    robossm_ros.format: demo-bag-1\n", "    7: demo-bag-1\n", "field 'custom_data key 7' must be a string"),
    ("  custom_data:\n", "  custom_data: [1, 2, 3]\n  old_custom_data:\n",
     "field 'custom_data' must be a mapping of key: value strings or null, got list [1, 2, 3]"),
    ("  version: 9\n", "  version: true\n", "field 'version' must be a non-negative integer, got bool True"),
    ("\n  message_count: ", "\n  message_count: -", "field 'message_count' must be a non-negative integer, got int -"),
    ("  - message_count: 30\n", "  - message_count: '30'\n",
     "field 'topics_with_message_count[1].message_count' must be a non-negative integer, got str '30'"),
    ("      name: /camera/wrist/image_raw\n", "      name: {a: 1}\n",
     "field 'topics_with_message_count[2].topic_metadata.name' must be a string, got dict {'a': 1}"),
    ("  storage_identifier: mcap\n", "  storage_identifier: 2026-01-01\n",
     "field 'storage_identifier' must be a string, got date datetime.date(2026, 1, 1)"),
    ("  relative_file_paths:\n  - ", "  relative_file_paths:\n  - [x]\n  - ",
     "field 'relative_file_paths[0]' must be a string, got list ['x']"),
    ("  relative_file_paths:\n  - ", "  relative_file_paths: x\n  old_paths:\n  - ",
     "field 'relative_file_paths' must be a list of strings, got str 'x'"),
    ("        depth: 1\n", "        depth: one\n",
     "field 'topics_with_message_count[0].topic_metadata.offered_qos_profiles[0].depth' must be a non-negative"),
])
def test_each_field_must_be_of_its_rosbag2_type(bag, old, new, says):
    assert says in refused(edit(bag, old, new))


def test_unknown_fields_are_left_alone_and_times_may_be_any_integer(bag):
    edit(bag, "  version: 9\n", "  version: 9\n  a_later_field: {x: [1, 2.5, true]}\n")
    edit(bag, "  starting_time:\n    nanoseconds_since_epoch: ", "  starting_time:\n    nanoseconds_since_epoch: -")
    info = load_metadata(bag)
    assert info["a_later_field"] == {"x": [1, 2.5, True]} and info["starting_time"]["nanoseconds_since_epoch"] < 0
    edit(bag, "  duration:\n    nanoseconds: ", "  duration:\n    nanoseconds: 0.5")
    assert "field 'duration.nanoseconds' must be an integer, got float" in refused(bag)


@pytest.mark.parametrize("record,says", [
    ("'[1, 2]'", "expected JSON {topic: CRC32 as 8 hex digits}, got '[1, 2]'"),
    ("'{\"/action\": 5}'", "expected JSON {topic: CRC32 as 8 hex digits}"),
    ("'{\"/action\": '", "Expecting value"),
    ("'" + "[" * 100_000 + "]" * 100_000 + "'", "nested deeper than 32 levels"),
])
def test_the_checksums_record_is_checked_when_metadata_is_loaded(bag, record, says):
    """Before: a list or a deep record failed after every message was read, as 'cannot read messages
    (truncated or corrupt bag): AttributeError / RecursionError', and `bags inspect` without --check passed."""
    text = (bag / "metadata.yaml").read_text()
    (bag / "metadata.yaml").write_text(re.sub(rf"    {re.escape(CHECKSUM_KEY)}: '[^']*'\n",
                                              lambda m: f"    {CHECKSUM_KEY}: {record}\n", text))
    msg = refused(bag)
    assert f"field 'custom_data.{CHECKSUM_KEY}': " in msg and says in msg, msg
    for read in (summarize_bag, read_episode):
        with pytest.raises(BagError, match=re.escape(f"field 'custom_data.{CHECKSUM_KEY}'")):
            read(bag)


def test_a_deep_generation_record_is_ignored_like_any_unreadable_one(bag):
    """The record is informative; one nested too deep raised RecursionError through `bags inspect`."""
    deep = "[" * 100_000 + "]" * 100_000
    edit(bag, "  custom_data:\n", f"  custom_data:\n    {GENERATION_KEY}: '{deep}'\n")
    assert generation_of(load_metadata(bag)) == {}
    assert summarize_bag(bag).info.generation == {}
    assert generation_of({"custom_data": {GENERATION_KEY: '{"dagger": {"beta": 0.5}}'}}) == {"dagger": {"beta": 0.5}}
