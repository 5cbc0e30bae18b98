"""Compressed MCAP chunks: each decompresses to no more than its header claims, and neither a chunk nor a
bag claims more than MAX_EXPANSION times its compressed bytes (beyond SMALL_BYTES).

rosbags decompresses a chunk whole and only then compares the result with the size the chunk's header
claims; zstd's run-length blocks turn 4 bytes into 128 KiB, so a 64 kB bag whose one chunk holds 3 kB of them
took 870 MB of memory to be refused as a "Chunk size mismatch" (a 1 MB bag: ~13 GB), through every reader
(`bags inspect` included). Here every chunk is decompressed through :func:`decompress_chunk` (installed in
rosbags' table of chunk decompressors, which hands each the claimed size): at most the claimed size plus one
byte is ever produced, and a claim over the rule is refused before anything is decompressed.
:func:`check_expansion` applies the same rule to the sum of all chunks' claims (the MCAP summary's chunk
index) and the bag's bytes on disk when the bag is opened, before any chunk is read.

Not covered: an MCAP file without a summary (a recording cut short) is held to the rule chunk by chunk
only, and rosbag2's other compression modes, ``file`` (rosbags decompresses each storage file whole into a
temporary directory) and ``message`` (each message whole), are not bounded; this package writes neither.
"""
from __future__ import annotations

from pathlib import Path

import lz4.frame
from rosbags.rosbag2 import storage_mcap

try:
    from compression import zstd  # Python 3.14
except ImportError:  # earlier Pythons: the backport rosbags also uses
    from backports import zstd

from robossm_ros.data.bag_format import BagError

MAX_EXPANSION = 1000
"""Most decompressed bytes per compressed byte, of a chunk and of a bag, beyond SMALL_BYTES. Rendered demo
images compress 1.3-16x (the shipped bags, noise-free synthetic ones); a demo whose cameras are black
throughout ~515x, a bag of black frames alone ~1100x; zstd's run-length blocks reach 32768x."""
SMALL_BYTES = 256 << 20
"""A chunk or a bag that decompresses to at most this many bytes is read whatever its ratio (a bag of
blank frames included); beyond it, MAX_EXPANSION holds."""


def over_limit(claimed: int, compressed: int) -> bool:
    """The rule: more than SMALL_BYTES decompressed, and more than MAX_EXPANSION per compressed byte."""
    return claimed > SMALL_BYTES and claimed > MAX_EXPANSION * compressed


def _zstd_at_most(data: bytes, limit: int) -> bytes:
    """The zstd frames of ``data`` decompressed, stopping once more than ``limit`` bytes came out."""
    out, n = [], 0
    while data:
        d = zstd.ZstdDecompressor()
        piece = d.decompress(data, max_length=limit - n + 1)
        out.append(piece)
        n += len(piece)
        if n > limit or not d.eof:  # more than claimed (rosbags says so), or a frame cut short
            break
        data = d.unused_data
    return b"".join(out)


def decompress_chunk(compression: str, data: bytes, claimed: int) -> bytes:
    """One chunk's records, never more than ``claimed`` bytes of them (fewer: rosbags refuses the size).

    Raises:
        ValueError: the claim breaks the rule (:func:`over_limit` of ``len(data)``), or
            the data decompresses to more than the claim.
    """
    if over_limit(claimed, len(data)):
        raise ValueError(f"an MCAP chunk claims {claimed} bytes from {len(data)} compressed: more than "
                         f"{MAX_EXPANSION}x and {SMALL_BYTES} bytes (a decompression bomb, not a recording)")
    if compression == "zstd":
        out = _zstd_at_most(data, claimed)
    else:
        out = lz4.frame.LZ4FrameDecompressor().decompress(data, max_length=claimed + 1)
    if len(out) > claimed:
        raise ValueError(f"an MCAP chunk decompresses to more than the {claimed} bytes its header claims "
                         f"(stopped there: a decompression bomb or a corrupt chunk)")
    return out


# rosbags looks chunk decompressors up in this table at each call, handing each (data, claimed size).
storage_mcap.DECOMPRESSORS.update(zstd=lambda data, size: decompress_chunk("zstd", data, size),
                                  lz4=lambda data, size: decompress_chunk("lz4", data, size))


def check_expansion(reader, loc: Path) -> None:
    """Refuse a bag whose chunks (as its MCAP summary indexes them) claim more than the rule allows
    (:func:`over_limit` of the bag's bytes on disk), before any chunk is read. An MCAP file without a
    summary is indexed by rosbags when opened, each chunk through :func:`decompress_chunk`.

    Raises:
        BagError: naming the bag, the bytes claimed and the bytes on disk.
    """
    storages = getattr(reader.storage, "storages", [reader.storage])
    claimed = sum(c.uncompressed_size for st in storages for c in getattr(st, "chunks", []))
    files = [p for p in (loc.iterdir() if loc.is_dir() else [loc]) if p.is_file()]
    on_disk = sum(p.stat().st_size for p in files)
    if over_limit(claimed, on_disk):
        raise BagError(f"{loc}: its MCAP chunks claim {claimed} bytes decompressed from {on_disk} bytes on disk: "
                       f"more than {MAX_EXPANSION}x and {SMALL_BYTES} bytes (a decompression bomb, not a recording)")
