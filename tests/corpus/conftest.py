"""The adversarial corpus (issue 12): shared fixtures and the tally printed at the end of the run.

Every case records what happened: ``clear_error`` (refused with one line naming the file / topic /
field), ``handled`` (bad input absorbed: the node keeps answering, the run keeps its records),
``unclear`` (refused, but the message is not one clear line), ``crash`` (a traceback or a dead
process), ``hang`` (no answer within its time limit); plus ``records_lost`` and ``orphans``
(processes left running).
"""
from __future__ import annotations

import contextlib
import os
import shutil
import stat
import tempfile
from collections import Counter
from pathlib import Path

import pytest

from tests.nodes.conftest import make_tiny_checkpoint, prompt_bags, ros_install, tiny_checkpoint  # noqa: F401

TALLY: Counter = Counter()
CASES: list[tuple[str, str, str]] = []  # (case, outcome, detail)


def record(case: str, outcome: str, detail: str = "") -> None:
    assert outcome in ("clear_error", "handled", "unclear", "crash", "hang"), outcome
    TALLY["cases"] += 1
    TALLY[outcome] += 1
    CASES.append((case, outcome, detail))


def pytest_terminal_summary(terminalreporter):
    if not TALLY:
        return
    tr = terminalreporter
    tr.section("adversarial corpus (issue 12)")
    keys = ("cases", "clear_error", "handled", "unclear", "crash", "hang", "records_lost", "orphans")
    tr.write_line("  ".join(f"{k}={TALLY.get(k, 0)}" for k in keys))
    for case, outcome, detail in CASES:
        if outcome not in ("clear_error", "handled"):
            tr.write_line(f"  {outcome}: {case}: {detail[:300]}")


@pytest.fixture
def tally():
    return record


NOBODY = 65534


@pytest.fixture
def open_tmp():
    """A temporary directory any user may enter and write: :func:`unreadable` runs as nobody when the tests
    run as root, and pytest's own temporary directories are private to their owner."""
    d = Path(tempfile.mkdtemp(prefix="robossm_corpus_"))
    d.chmod(0o777)
    try:
        yield d
    finally:
        for p in [d, *d.rglob("*")]:
            if not p.is_symlink():
                p.chmod(0o777 if p.is_dir() else 0o666)
        shutil.rmtree(d)


@contextlib.contextmanager
def unreadable(path: Path):
    """``path`` chmod 000 meanwhile, and this process unable to get past that: root reads anything, so as
    root the effective uid and gid are nobody's meanwhile (the real ones stay root's, to switch back)."""
    mode = stat.S_IMODE(path.stat().st_mode)
    path.chmod(0)
    as_root = os.geteuid() == 0
    try:
        if as_root:
            os.setegid(NOBODY)
            os.seteuid(NOBODY)
        yield path
    finally:
        if as_root:
            os.seteuid(0)
            os.setegid(0)
        path.chmod(mode)
