"""Inputs that stand for far more than their size: YAML alias bombs and zstd run-length bombs (issue 33).

No import of the modules that defend against them, so a test can build them with those defences absent."""
from __future__ import annotations

from pathlib import Path
from unittest import mock

from rosbags.rosbag2 import storage_mcap

from robossm_ros.data import bag_write
from robossm_ros.data.cli import synthetic_episode


def alias_bomb(levels: int, indent: str = "") -> str:
    """"Billion laughs": each level a list of nine aliases of the level below (9**levels strings)."""
    lines = [f'{indent}lol0: &a0 ["lol"]']
    lines += [f"{indent}lol{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]" for i in range(1, levels + 1)]
    return "\n".join(lines) + "\n"


def rle_frames(n_bytes: int) -> bytes:
    """One zstd frame of run-length blocks of zeros, n_bytes of them (4 bytes per 128 KiB: 32768x)."""
    block = 128 << 10
    out = bytearray(b"\x28\xb5\x2f\xfd\x00\x38")  # magic; no content size; window 128 KiB
    sizes = [block] * (n_bytes // block) + ([n_bytes % block] if n_bytes % block else [])
    for i, size in enumerate(sizes):
        last = 1 if i == len(sizes) - 1 else 0
        out += (last | 1 << 1 | size << 3).to_bytes(3, "little") + b"\x00"  # an RLE block of `size` zeros
    return bytes(out)


def lying_chunk_bag(path: Path, extra: int = 400 << 20) -> Path:
    """A demo bag whose first chunk holds, after its records, ``extra`` zeros the chunk's header does not
    claim (64 kB on disk for 400 MiB)."""
    real, state = storage_mcap.zstd.compress, {"n": 0}

    def compress(data, *args, **kwargs):
        state["n"] += 1
        return real(data, *args, **kwargs) + (rle_frames(extra) if state["n"] == 1 else b"")

    with mock.patch.object(storage_mcap.zstd, "compress", compress):
        return bag_write.write_episode(path, synthetic_episode(steps=8, image_size=32, seed=3))
