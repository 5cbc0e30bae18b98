"""Summary: what ``robossm bags inspect`` prints about a bag (topics, counts, duration, storage,
compression, demo info), from its index, without decoding the streams."""
from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

from robossm_ros.data.bag_messages import bag_location, open_reader, read_messages
from robossm_ros.data.bag_read import info_from_msg, info_with_metadata
from robossm_ros.data.contract import TopicMap, load_contract
from robossm_ros.data.episode import EpisodeInfo


@dataclass
class BagSummary:
    """What ``robossm bags inspect`` prints; read from the index, without decoding images."""

    path: Path
    storage: str  # "mcap" / "sqlite3"
    size_bytes: int  # on disk, all files of the bag
    message_count: int
    start_ns: int
    duration_ns: int  # last message minus first message
    topics: list[tuple[str, str, int]]  # (topic, type, message count)
    compression: str  # "zstd chunks", "zstd file", ...
    info: EpisodeInfo | None  # from demo_info, if the bag has it
    custom_data: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        d = asdict(self)
        d["path"] = str(self.path)
        return d


def summarize_bag(path: str | Path, topics: TopicMap | None = None) -> BagSummary:
    """Topics, counts, duration and demo info of one bag, from its index (fast).

    Raises:
        BagError: not a bag, or it cannot be opened.
    """
    loc = bag_location(Path(path))
    topics = topics or TopicMap()
    reader, meta = open_reader(loc)
    try:
        counts: dict[tuple[str, str], int] = {}
        for c in reader.connections:
            counts[(c.topic, c.msgtype)] = counts.get((c.topic, c.msgtype), 0) + c.msgcount
        info = None
        info_conns = [c for c in reader.connections if c.topic == topics.resolve("demo_info")
                      and c.msgtype == load_contract().demo_info_type]
        if info_conns:
            for _, _, msg in read_messages(reader, loc, meta, {"demo_info": info_conns}, decode=True,
                                           check=False, what="the demo_info message"):
                info = info_with_metadata(info_from_msg(msg), meta)
                break  # the first one (latched, written once); the rest of the bag stays unread
        files = [p for p in (loc.iterdir() if loc.is_dir() else [loc]) if p.is_file()]
        storage = "mcap" if any(p.suffix == ".mcap" for p in files) else "sqlite3"
        # rosbags keeps each MCAP file's chunk index; "storage" compression shows only there.
        storages = getattr(reader.storage, "storages", [reader.storage])
        chunks = ",".join(sorted({c.compression for st in storages for c in getattr(st, "chunks", [])} - {""}))
        mode = reader.compression_mode
        compression = f"{reader.compression_format} {mode}" if mode else (f"{chunks} chunks" if chunks else "none")
        n = reader.message_count
        return BagSummary(
            path=loc, storage=storage, size_bytes=sum(p.stat().st_size for p in files), message_count=n,
            start_ns=reader.start_time if n else 0, duration_ns=max(0, reader.duration - 1) if n else 0,
            topics=[(t, ty, c) for (t, ty), c in sorted(counts.items())], compression=compression,
            info=info, custom_data=dict((meta or {}).get("custom_data") or {}))
    finally:
        reader.close()

