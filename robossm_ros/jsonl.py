"""Append-only JSON-lines files that survive being killed mid-write (ROS-free).

Evaluation records (``episodes.jsonl``) are appended one finished episode at a time, so a stopped run
keeps what it finished. A process killed while writing can leave the last line half-written:

- :func:`read_jsonl` skips any line that is not a JSON object nested at most MAX_DEPTH levels (with a
  one-line note naming the file and line), so the records before and after it are kept;
- :func:`append_jsonl` starts on a fresh line when the file does not end with a newline, so the next
  record is never glued onto a half-written one (which would lose both), and refuses a row that
  :func:`read_jsonl` would skip (nested deeper than MAX_DEPTH), so nothing written is lost on reading.
"""
from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Any

from robossm_ros.data.parsing import MAX_DEPTH, check_depth, load_json


def append_jsonl(path: str | Path, row: dict[str, Any], fsync: bool = True) -> None:
    """Append ``row`` as one JSON line to ``path`` (created with its directory if needed).

    Raises:
        ValueError: ``row`` nests deeper than MAX_DEPTH levels (:func:`read_jsonl` would skip it).
        TypeError: ``row`` holds something JSON cannot (from ``json.dumps``); nothing is written.
    """
    check_depth(row, MAX_DEPTH)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    data = (json.dumps(row) + "\n").encode()
    with open(path, "ab+") as f:
        f.seek(0, os.SEEK_END)
        if f.tell() > 0:
            f.seek(-1, os.SEEK_END)
            if f.read(1) != b"\n":  # a half-written last line: leave it alone, start a new one
                data = b"\n" + data
        f.seek(0, os.SEEK_END)
        f.write(data)
        f.flush()
        if fsync:
            os.fsync(f.fileno())


def read_jsonl(path: str | Path, quiet: bool = False) -> list[dict[str, Any]]:
    """The JSON objects of ``path``, one per line, skipping blank and unreadable lines ([] if absent); none
    nested deeper than MAX_DEPTH levels, so what reads them (and writes them again) never runs out of stack.

    A line that is not a JSON object (cut short by an interrupted write, or garbage) is reported on
    stderr as ``path:line: ignoring ...`` unless ``quiet``; the episode it held is simply redone.
    """
    path = Path(path)
    if not path.exists():
        return []
    rows = []
    with open(path, "rb") as f:
        for n, raw in enumerate(f, 1):
            text = raw.decode("utf-8", errors="replace").strip()
            if not text:
                continue
            try:
                row = load_json(text)
            except ValueError:  # not JSON, or nested deeper than MAX_DEPTH (which no record is)
                row = None
            if not isinstance(row, dict):
                if not quiet:
                    print(f"{path}:{n}: ignoring an incomplete or unreadable line ({len(text)} bytes)",
                          file=sys.stderr, flush=True)
                continue
            rows.append(row)
    return rows
