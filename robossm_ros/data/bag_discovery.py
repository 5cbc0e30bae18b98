"""Many bags: finding the bags under paths, directories and glob patterns, and reading them all."""
from __future__ import annotations

import glob
import stat
import warnings
from collections.abc import Iterable, Iterator
from pathlib import Path

from robossm_ros.data.bag_format import BagError, is_bag_dir, path_stat
from robossm_ros.data.bag_read import read_episode
from robossm_ros.data.episode import Episode, EpisodeInfo

_GLOB_CHARS = set("*?[")


def find_bags(sources: str | Path | Iterable[str | Path]) -> list[Path]:
    """Expand bag paths, directories of bags and glob patterns into a sorted list of bags.

    A directory is a bag if it has metadata.yaml or storage files (a storage file without
    metadata.yaml is reported when read); any other directory is searched recursively. Hidden
    entries (names starting with '.', e.g. an in-progress write_episode) are skipped.

    Raises:
        BagError: a source does not exist, matches nothing, or holds no bag.
    """
    if isinstance(sources, (str, Path)):
        sources = [sources]
    found: list[Path] = []
    for source in sources:
        text = str(source)
        if _GLOB_CHARS & set(text):
            matches = sorted(Path(m) for m in glob.glob(text))
            if not matches:
                raise BagError(f"{text}: no file or directory matches this pattern")
        else:
            matches = [Path(text)]
        for m in matches:
            bags = list(_walk(m))
            if not bags:
                raise BagError(f"{m}: no rosbag2 bags found (expected bag directories with metadata.yaml)")
            found += bags
    return sorted(dict.fromkeys(found))


def _walk(path: Path, seen: set[tuple[int, int]] | None = None) -> Iterator[Path]:
    """The bags under ``path``. Symbolic links are followed, but every directory is entered once
    (``seen`` holds (device, inode) of the directories visited): a link back up the tree (a symlink
    loop) would otherwise recurse for ever, hanging `bags inspect`, node start-up and prompt changes."""
    st = path_stat(path)  # a BagError naming it if it cannot be read
    if st is None:
        raise BagError(f"{path}: does not exist")
    if not stat.S_ISDIR(st.st_mode):
        yield path  # a file: read_episode says whether it is a bag
        return
    seen = set() if seen is None else seen
    key = (st.st_dev, st.st_ino)
    if key in seen:  # a loop, or a second link to a directory already searched
        return
    seen.add(key)
    if is_bag_dir(path) or any(path.glob("*.mcap")) or any(path.glob("*.db3")):
        yield path
        return
    try:
        children = sorted(path.iterdir())
    except OSError as exc:  # e.g. permission denied
        raise BagError(f"{path}: directory cannot be read ({exc.strerror or exc})") from None
    for child in children:
        if child.name.startswith("."):
            continue
        cst = path_stat(child)
        if cst is not None and stat.S_ISDIR(cst.st_mode):
            yield from _walk(child, seen)


def bag_task(bag: str | Path, info: EpisodeInfo | None) -> str:
    """The task of the bag ``bag`` whose demo_info is ``info``: the one it records, else (a bag recorded
    elsewhere carries no demo_info) the name of the folder it sits in, one folder per task as
    ``robossm demos generate`` lays them out."""
    return info.task if info is not None and info.task else Path(bag).parent.name


def iter_episodes(sources: str | Path | Iterable[str | Path], skip_bad: bool = False,
                  skipped: list[tuple[Path, str]] | None = None, **kwargs) -> Iterator[tuple[Path, Episode]]:
    """Yield ``(bag_path, Episode)`` for every bag in ``sources`` (see :func:`find_bags`).

    Args:
        sources: bag paths, directories of bags, glob patterns.
        skip_bad: on a BagError, warn, record ``(path, reason)`` in ``skipped`` and go on.
        skipped: a list that receives the skipped bags.
        **kwargs: passed to :func:`read_episode` (topics, info, image_size, pairing, max_lag_s).

    Raises:
        BagError: the first bad bag when ``skip_bad`` is False.
    """
    for bag in find_bags(sources):
        try:
            ep = read_episode(bag, **kwargs)
        except BagError as exc:
            if not skip_bad:
                raise
            warnings.warn(f"skipping bad bag {bag}: {exc}", stacklevel=2)
            if skipped is not None:
                skipped.append((bag, str(exc)))
            continue
        yield bag, ep


class EpisodeList(list):
    """A list of Episodes that also says where each came from and which bags were skipped."""

    def __init__(self, episodes=(), paths=(), skipped=()):
        super().__init__(episodes)
        self.paths: list[Path] = list(paths)  # paths[i] is the bag of self[i]
        self.skipped: list[tuple[Path, str]] = list(skipped)  # (bag, reason)


def read_episodes(sources: str | Path | Iterable[str | Path], skip_bad: bool = False,
                  **kwargs) -> EpisodeList:
    """Read every bag in ``sources`` (paths, directories of bags, globs), in sorted path order.

    Returns:
        An :class:`EpisodeList` (a list of Episode) with ``.paths`` and ``.skipped``.

    Raises:
        BagError: the first bad bag (``skip_bad=False``), or no bag could be read at all.
    """
    skipped: list[tuple[Path, str]] = []
    pairs = list(iter_episodes(sources, skip_bad=skip_bad, skipped=skipped, **kwargs))
    if not pairs:
        raise BagError("no bag could be read: " + "; ".join(r for _, r in skipped))
    return EpisodeList([e for _, e in pairs], [p for p, _ in pairs], skipped)

