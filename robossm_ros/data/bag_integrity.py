"""Integrity of a bag: message counts and CRC32 checksums per topic, recorded in metadata.yaml when a
bag is written and compared there with what a reader read."""
from __future__ import annotations

import json
import re
import zlib
from collections.abc import Iterable
from pathlib import Path

from robossm_ros.data.bag_format import BagError
from robossm_ros.data.parsing import load_json

CHECKSUM_KEY = "robossm_ros.crc32"  # custom_data key: JSON {topic: crc32 of its serialized messages, in order}


class Tally:
    """Per topic: how many messages went by and the running CRC32 of their serialized bytes, in order.

    The writer records ``checksums()`` under :data:`CHECKSUM_KEY`; every reader tallies what it reads
    the same way and hands the tally to :func:`check_integrity`.
    """

    def __init__(self, topics: Iterable[str] = ()) -> None:
        # Topics a reader asked for start at 0, so one of which no message survived is still compared.
        self.counts: dict[str, int] = dict.fromkeys(topics, 0)
        self.crcs: dict[str, int] = {}

    def add(self, topic: str, data: bytes | memoryview) -> None:
        self.counts[topic] = self.counts.get(topic, 0) + 1
        self.crcs[topic] = zlib.crc32(data, self.crcs.get(topic, 0))

    def checksums(self) -> str:
        """The value stored under :data:`CHECKSUM_KEY`: JSON {topic: 8 hex digits}."""
        return json.dumps({k: f"{v:08x}" for k, v in self.crcs.items()})


_CRC = re.compile(r"[0-9a-f]{8}")


def recorded_checksums(text: str) -> dict[str, str]:
    """The checksums record (the value of :data:`CHECKSUM_KEY`, as :meth:`Tally.checksums` writes it):
    {topic: 8 hex digits}.

    Raises:
        ValueError: one line saying what the text is instead (not JSON, nested, not that mapping).
    """
    value = load_json(text)  # not JSON, or nested deeper than any JSON value may be: ValueError
    if not isinstance(value, dict) or not all(isinstance(v, str) and _CRC.fullmatch(v) for v in value.values()):
        shown = text[:80] + ("..." if len(text) > 80 else "")
        raise ValueError(f"expected JSON {{topic: CRC32 as 8 hex digits}}, got {shown!r}")
    return value


def _meta_counts(meta: dict | None) -> dict[str, int]:
    """topic -> message count recorded in metadata.yaml ({} for a bare .mcap). The fields' types were checked
    when it was loaded (:func:`~robossm_ros.data.bag_metadata.load_metadata`), and rosbags opens no bag
    that lacks one of them."""
    out: dict[str, int] = {}
    for t in (meta or {}).get("topics_with_message_count") or []:
        name = t["topic_metadata"]["name"]
        out[name] = out.get(name, 0) + t["message_count"]
    return out


def check_integrity(src: Path, meta: dict | None, tally: Tally) -> None:
    """Compare what was read (messages and CRC32 per topic) with what metadata.yaml recorded.

    Args:
        src: the bag, for the error message.
        meta: its parsed metadata.yaml (None for a bare .mcap: nothing to compare with).
        tally: the messages read.

    Raises:
        BagError: a topic holds fewer or more messages than recorded, or its bytes fail the checksum.
    """
    # metadata.yaml's counts were written when the recording closed; fewer messages in the
    # storage file means it was cut short or damaged since.
    recorded = _meta_counts(meta)
    for topic, n in tally.counts.items():
        if topic in recorded and n != recorded[topic]:
            raise BagError(f"{src}: topic {topic!r}: metadata.yaml lists {recorded[topic]} messages "
                           f"but the storage file holds {n} (truncated or corrupt bag)")
    sums = ((meta or {}).get("custom_data") or {}).get(CHECKSUM_KEY)
    if sums:
        for topic, crc in recorded_checksums(sums).items():
            if topic in tally.crcs and f"{tally.crcs[topic]:08x}" != crc:
                raise BagError(f"{src}: topic {topic!r}: message data fails its CRC32 checksum "
                               f"(corrupt bag: bytes changed since it was written)")
