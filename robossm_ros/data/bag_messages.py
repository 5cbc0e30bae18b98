"""Opening a bag and the one loop over its messages.

Every reader gets its messages from :func:`read_messages` (an Episode's streams, a player's raw bytes,
the summary's demo info), so each gets the same checks: storage that cannot be read is a
:class:`~robossm_ros.data.bag_format.BagError` naming the bag, and what was read is compared with
metadata.yaml's counts and checksums (:mod:`robossm_ros.data.bag_integrity`). metadata.yaml itself is
read by :func:`~robossm_ros.data.bag_metadata.load_metadata`; compressed chunks decompress within bounds
(:mod:`robossm_ros.data.bag_chunks`).
"""
from __future__ import annotations

import stat
from collections.abc import Iterable, Iterator
from pathlib import Path, PurePath

from rosbags.rosbag2 import Reader, Writer

from robossm_ros.data.bag_chunks import check_expansion
from robossm_ros.data.bag_format import BagError, check_regular_file, is_bag_dir, path_stat, typestore
from robossm_ros.data.bag_integrity import Tally, check_integrity
from robossm_ros.data.bag_metadata import load_metadata
from robossm_ros.data.contract import OPTIONAL_ROLES, REQUIRED_ROLES, ROLES, TopicMap, load_contract

TOPIC_MAP_HINT = "Bags recorded with other topic names need a TopicMap."  # ends a missing-topic error


def bag_location(path: Path) -> Path:
    """The path rosbags should open: a bag directory, or a bare .mcap file.

    Raises:
        BagError: ``path`` does not exist or is not a bag (a directory of storage files without
            metadata.yaml is named as an incomplete recording).
    """
    st = path_stat(path)
    if st is None:
        raise BagError(f"{path}: does not exist")
    if stat.S_ISDIR(st.st_mode):
        if is_bag_dir(path):
            return path
        if any(path.glob("*.mcap")) or any(path.glob("*.db3")):
            raise BagError(f"{path}: has storage files but no metadata.yaml (incomplete recording? "
                           f"rosbag2 writes metadata.yaml last)")
        raise BagError(f"{path}: not a rosbag2 bag (expected a directory with metadata.yaml)")
    check_regular_file(path)
    if path.suffix == ".mcap":
        if (path.parent / "metadata.yaml").is_file():
            return path.parent
        return path
    if path.name == "metadata.yaml":
        return path.parent
    raise BagError(f"{path}: not a rosbag2 bag (expected a bag directory or an .mcap file)")


def open_reader(loc: Path) -> tuple[Reader, dict | None]:
    """An opened rosbags Reader for ``loc`` and its parsed metadata.yaml (None for a bare .mcap).

    Fast path: a single uncompressed-file MCAP bag is opened through its .mcap file; everything
    else (split bags, sqlite3, file compression) goes through rosbags' directory reader.

    Raises:
        BagError: metadata.yaml is invalid or lists a missing file, or the storage cannot be opened.
    """
    meta = load_metadata(loc) if loc.is_dir() else None  # checked: each field of its type
    target = loc
    if meta is not None:
        files = meta.get("relative_file_paths") or []
        for name in files:  # a FIFO among them would block the reader for ever
            check_regular_file(loc / PurePath(name).name)
        if (meta.get("storage_identifier") == "mcap" and len(files) == 1
                and (meta.get("compression_mode") or "none").lower() == "none"
                and meta.get("version", Writer.VERSION_LATEST + 1) <= Writer.VERSION_LATEST):
            target = loc / PurePath(files[0]).name
            if not target.is_file():
                raise BagError(f"{loc}: metadata.yaml lists storage file {files[0]!r}, which is missing")
    try:
        reader = Reader(target)
        reader.open()
    except Exception as exc:  # rosbags raises many types for damaged files
        raise BagError(f"{loc}: cannot open bag (truncated or corrupt?): {type(exc).__name__}: {exc}") from exc
    try:
        check_expansion(reader, loc)  # before any chunk is read
    except BagError:
        reader.close()
        raise
    return reader, meta


def select_connections(reader: Reader, src: Path, topics: TopicMap,
                       roles: Iterable[str] = ROLES, optional: Iterable[str] = OPTIONAL_ROLES,
                       hint: str = TOPIC_MAP_HINT) -> dict[str, list]:
    """role -> the bag's connections of that role's topic, for each of ``roles``; a missing topic is
    an error unless the role is ``optional``, a wrong message type always is.

    Raises:
        BagError: naming the topic, its role and what the bag has (``hint`` ends a missing-topic error).
    """
    contract = load_contract()
    by_topic: dict[str, list] = {}
    for c in reader.connections:
        by_topic.setdefault(c.topic, []).append(c)
    present = sorted(by_topic)
    chosen = {}
    for role in roles:
        name = topics.resolve(role)
        conns = by_topic.get(name, [])
        if not conns:
            if role in optional:
                continue
            raise BagError(f"{src}: missing topic {name!r} ({role}); the bag has {present}. {hint}")
        want = contract.topics[role].type
        wrong = sorted({c.msgtype for c in conns} - {want})
        if wrong:
            raise BagError(f"{src}: topic {name!r} ({role}) has type {wrong[0]}, expected {want}")
        chosen[role] = conns
    return chosen


def read_messages(reader: Reader, loc: Path, meta: dict | None, chosen: dict[str, list], *,
                  decode: bool = False, check: bool = True, what: str = "messages (truncated or corrupt bag)"
                  ) -> Iterator[tuple[str, int, object]]:
    """The one loop over a bag's messages: those of the ``chosen`` connections, in storage order.

    Counts and CRC32s per topic are tallied on the way and, after the last message, compared with
    metadata.yaml (:func:`~robossm_ros.data.bag_integrity.check_integrity`).

    Args:
        reader: an opened Reader (see :func:`open_reader`); the caller closes it.
        loc: the bag (see :func:`bag_location`), for error messages.
        meta: its parsed metadata.yaml, or None.
        chosen: role -> connections, as :func:`select_connections` returns.
        decode: yield messages decoded through the typestore instead of raw CDR bytes.
        check: compare with metadata.yaml after the last message (a partial read, such as the
            summary's demo_info, has nothing to compare).
        what: what is being read, for the error message ``"{loc}: cannot read {what}: ..."``.

    Yields:
        ``(role, log time ns, message)``; the message is ``bytes`` unless ``decode``.

    Raises:
        BagError: the storage cannot be read or a message cannot be decoded (truncated or corrupt),
            or what was read disagrees with metadata.yaml.
    """
    role_of = {id(c): role for role, conns in chosen.items() for c in conns}
    tally = Tally(conns[0].topic for conns in chosen.values())
    try:
        store = typestore() if decode else None
        for conn, log_ns, raw in reader.messages(connections=[c for conns in chosen.values() for c in conns]):
            tally.add(conn.topic, raw)
            msg = store.deserialize_cdr(raw, conn.msgtype) if decode else bytes(raw)
            yield role_of[id(conn)], log_ns, msg  # an error in the caller's loop body stays the caller's
        if check:
            check_integrity(loc, meta, tally)
    except BagError:
        raise
    except Exception as exc:
        raise BagError(f"{loc}: cannot read {what}: {type(exc).__name__}: {exc}") from exc


def read_raw_messages(path: str | Path, topics: TopicMap | None = None,
                      roles: Iterable[str] = REQUIRED_ROLES, hint: str = TOPIC_MAP_HINT
                      ) -> tuple[Path, list[tuple[int, str, bytes]]]:
    """The serialized (CDR) messages of ``roles`` in log-time order, undecoded: what a player
    republishes byte for byte. The same checks as :func:`~robossm_ros.data.bag_read.read_episode`
    (missing topic, wrong type, truncated or corrupt storage, message counts and checksums), without
    decoding.

    Returns:
        (the bag's location, [(log time ns, role, raw bytes)]).

    Raises:
        BagError: naming the file and what is wrong (``hint`` is appended to a missing-topic error).
    """
    topics = topics or TopicMap()
    loc = bag_location(Path(path))
    reader, meta = open_reader(loc)
    try:
        chosen = select_connections(reader, loc, topics, list(roles), optional=(), hint=hint)
        msgs = [(log_ns, role, raw) for role, log_ns, raw in read_messages(reader, loc, meta, chosen)]
    finally:
        reader.close()
    msgs.sort(key=lambda m: m[0])
    return loc, msgs
