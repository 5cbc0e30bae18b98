"""The wire contract is read from msg_specs/ (never duplicated) and validated."""
from __future__ import annotations

import shutil

import pytest
import yaml

from robossm_ros.data.bag_format import typestore
from robossm_ros.data.contract import ROLES, TopicMap, load_contract
from robossm_ros.data.episode import ACTION_NAMES, PROPRIO_DIM
from robossm_ros.resources import share_dir


def test_contract_matches_topics_yaml():
    spec_dir = share_dir("msg_specs")
    doc = yaml.safe_load((spec_dir / "topics.yaml").read_text())
    c = load_contract()
    assert c.source == spec_dir.resolve()
    assert c.control_rate_hz == doc["control_rate_hz"] == 20.0
    assert c.period_ns == 50_000_000
    for role in ROLES:
        assert c.topics[role].name == doc["topics"][role]["name"]
        assert c.topics[role].type == doc["topics"][role]["type"]
    assert c.joint_names == tuple(doc["topics"]["joint_states"]["joint_names"])
    assert len(c.joint_names) == PROPRIO_DIM
    assert c.action_names == ACTION_NAMES
    assert c.demo_info_msgdef == (spec_dir / "DemoInfo.msg").read_text()


def test_demo_info_is_registered_from_the_msg_file():
    c = load_contract()
    fields = [name for name, _ in typestore().fielddefs[c.demo_info_type][1]]
    assert fields == ["header", "suite", "task", "language", "init_state_index", "success"]


def test_topic_map_defaults_resolution_and_overrides():
    tm = TopicMap()
    c = load_contract()
    assert {r: getattr(tm, r) for r in ROLES} == {r: c.topics[r].name for r in ROLES}
    assert tm.resolve("joint_states") == "/joint_states"
    assert tm.resolve("agentview_image") == "/camera/agentview/image_raw"
    tm = TopicMap.from_overrides(["wrist_image=/hand/image_raw", "namespace=/robot1"])
    assert tm.resolve("wrist_image") == "/hand/image_raw"  # absolute names ignore the namespace
    assert tm.resolve("action") == "/robot1/action"
    assert TopicMap.from_overrides({"action": "cmd"}).resolve("action") == "/cmd"
    with pytest.raises(ValueError, match="unknown role 'camera'"):
        TopicMap.from_overrides(["camera=/x"])
    with pytest.raises(ValueError, match="expected ROLE=TOPIC"):
        TopicMap.from_overrides(["wrist_image"])
    with pytest.raises(ValueError, match="two roles share a topic"):
        TopicMap(wrist_image="camera/agentview/image_raw")
    with pytest.raises(ValueError, match="TopicMap.action must be a non-empty topic name"):
        TopicMap(action="")
    with pytest.raises(ValueError, match="joint_names must be 9 distinct names"):
        TopicMap(joint_names=("a", "b"))
    with pytest.raises(ValueError, match="namespace must be absolute"):
        TopicMap(namespace="robot1")


@pytest.mark.parametrize("edit, match", [
    (lambda d: d["topics"].pop("wrist_image"), "missing roles \\['wrist_image'\\]"),
    (lambda d: d["topics"]["action"].update(name="/action"), "must be relative"),
    (lambda d: d["topics"]["action"].update(action_names=["x"] * 7), "action_names must be"),
    (lambda d: d["topics"]["joint_states"].update(joint_names=["a"]), "must list 9 names"),
    (lambda d: d["topics"]["wrist_image"].update(encoding="bgr8"), "encoding must be 'rgb8'"),
    (lambda d: d["topics"]["demo_info"].update(msg_file="Nope.msg"), "Nope.msg: cannot read"),
    (lambda d: d.update(control_rate_hz=0), "control_rate_hz must be a positive number"),
])
def test_broken_contract_names_file_and_field(tmp_path, edit, match):
    spec = tmp_path / "msg_specs"
    shutil.copytree(share_dir("msg_specs"), spec)
    doc = yaml.safe_load((spec / "topics.yaml").read_text())
    edit(doc)
    (spec / "topics.yaml").write_text(yaml.safe_dump(doc))
    with pytest.raises(ValueError, match=match) as err:
        load_contract(spec)
    assert str(spec) in str(err.value)


def test_every_stamp_spacing_and_rate_default_is_the_contract_s(monkeypatch):
    """The control rate lives in topics.yaml only: with the contract at 10 Hz, generated stamps are 100 ms
    apart and the nodes' rate defaults are 10 Hz."""
    import dataclasses

    import numpy as np

    from robossm_ros.bench.runtime import random_episodes
    from robossm_ros.data import contract
    from robossm_ros.data.cli import synthetic_episode
    from robossm_ros.nodes import params

    slow = dataclasses.replace(load_contract(), control_rate_hz=10.0)
    monkeypatch.setattr(contract, "_load_cached", lambda spec_dir: slow)
    assert load_contract().period_ns == 100_000_000
    for ep in (synthetic_episode(steps=3, image_size=8), random_episodes(1, 3, 8)[0]):
        assert np.all(np.diff(ep.stamps_ns) == 100_000_000)
    rate = {p.name: p.default for p in params.parameters.__wrapped__()}["control_rate_hz"]
    assert rate == 10.0
