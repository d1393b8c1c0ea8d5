"""Row-chunked zarr (format 2) arrays written and read chunk by chunk, with a checksum per chunk.

The episode store (``pinchbot.data.store``) keeps its arrays in the zarr v2 layout, so zarr, Diffusion
Policy and DP3 read them as usual; this module writes and reads the chunk files itself so that every
chunk is checked before it is decompressed:

* each array is chunked along rows only (other dimensions whole), chunk ``i`` holds rows
  ``[i * C, (i + 1) * C)`` in the file ``NAME/i.0...0`` (``.`` separator), Blosc-LZ4 compressed;
* writing a chunk returns ``[nbytes, crc32]`` of its file; the store keeps these in its manifest;
* ``read_rows`` compares a chunk file's size and CRC-32 with the manifest BEFORE decompressing it, so
  a missing, truncated, zero-filled or otherwise altered chunk is a ``DamagedStoreError`` naming the
  array and the chunk, never zeros (zarr's reading of a missing chunk) and never a crash in the
  decompressor. Blosc runs single-threaded (``numcodecs.blosc.use_threads = False``): its threads do
  not survive a fork (data loader workers).

Chunk files of a store being written in place (durable collection) are written through
``utils.io.atomic_write_bytes`` (temporary sibling, fsync, rename), so a killed writer leaves each
chunk either as it was or as it is after the write.
"""

from __future__ import annotations

import json
import math
import zlib
from pathlib import Path

import numpy as np

from pinchbot.utils.io import atomic_write_bytes, atomic_write_json

_COMPRESSOR = {"id": "blosc", "cname": "lz4", "clevel": 5, "shuffle": 1, "blocksize": 0}


class DamagedStoreError(ValueError):
    """A chunk of a store is missing, truncated or altered; the message names the array and chunk."""


def _codec(meta: dict):
    import numcodecs
    import numcodecs.blosc

    numcodecs.blosc.use_threads = False
    if meta.get("filters"):
        raise DamagedStoreError(f"zarr filters {meta['filters']} are not supported by PinchBot stores")
    return numcodecs.get_codec(meta["compressor"]) if meta.get("compressor") else None


def write_group(path: Path) -> None:
    atomic_write_json(path / ".zgroup", {"zarr_format": 2})


def create_array(path: Path, row_shape: tuple, chunk_rows: int, dtype: str) -> None:
    """Write ``.zarray`` of an empty (0, *row_shape) array at folder ``path``."""
    dt = np.dtype(dtype)
    fill = False if dt == np.bool_ else 0
    meta = {
        "zarr_format": 2,
        "shape": [0, *row_shape],
        "chunks": [chunk_rows, *row_shape],
        "dtype": dt.str,
        "compressor": _COMPRESSOR,
        "fill_value": fill,
        "order": "C",
        "filters": None,
        "dimension_separator": ".",
    }
    atomic_write_json(path / ".zarray", meta)


def checksum(data: bytes) -> list[int]:
    """``[nbytes, crc32]`` of a chunk file's bytes."""
    return [len(data), zlib.crc32(data) & 0xFFFFFFFF]


class ChunkedArray:
    """One row-chunked zarr v2 array of a store (``name`` like ``"data/point_cloud"``)."""

    def __init__(self, root: Path, name: str):
        self.root, self.name = Path(root), name
        self.path = self.root / name
        try:
            self.meta = json.loads((self.path / ".zarray").read_text())
        except FileNotFoundError:
            raise DamagedStoreError(f"{self.root}: array {name} is missing (no {name}/.zarray)") from None
        except ValueError as e:
            raise DamagedStoreError(f"{self.root}: {name}/.zarray is not valid JSON ({e})") from e
        self.dtype = np.dtype(self.meta["dtype"])
        self.chunk_rows = int(self.meta["chunks"][0])
        self.row_shape = tuple(int(v) for v in self.meta["shape"][1:])
        if tuple(self.meta["chunks"][1:]) != self.row_shape or self.meta.get("order", "C") != "C":
            raise DamagedStoreError(
                f"{self.root}: {name} is not chunked by rows only (chunks {self.meta['chunks']})"
            )
        self._sep = self.meta.get("dimension_separator", ".")
        # Version-1 stores (zarr's own writer, no manifest) omit chunks that are all fill value;
        # where that can happen legitimately the store sets this and a missing chunk reads as fill.
        self.missing_is_fill = False
        self._codec = _codec(self.meta)

    @property
    def rows(self) -> int:
        return int(self.meta["shape"][0])

    def n_chunks(self, rows: int) -> int:
        return math.ceil(rows / self.chunk_rows)

    def key(self, i: int) -> str:
        return self._sep.join([str(i)] + ["0"] * len(self.row_shape))

    def chunk_path(self, i: int) -> Path:
        return self.path / self.key(i)

    def describe(self, i: int) -> str:
        lo = i * self.chunk_rows
        return f"{self.name} chunk {self.key(i)} (rows {lo}..{lo + self.chunk_rows - 1})"

    def set_rows(self, rows: int) -> None:
        """Rewrite ``.zarray`` with ``rows`` rows (atomically)."""
        self.meta["shape"] = [int(rows), *self.row_shape]
        atomic_write_json(self.path / ".zarray", self.meta)

    def encode(self, block: np.ndarray) -> bytes:
        """File bytes of a chunk holding ``block`` (up to ``chunk_rows`` rows, padded with zeros)."""
        full = np.zeros((self.chunk_rows, *self.row_shape), dtype=self.dtype)
        full[: len(block)] = block
        raw = full.tobytes()
        return bytes(self._codec.encode(raw)) if self._codec is not None else raw

    def write_encoded(self, i: int, data: bytes, atomic: bool = True) -> None:
        """Write a chunk file: atomically (temporary + fsync + rename), or plainly inside a folder
        that is itself temporary (an atomic store's ``.NAME.*.tmp``)."""
        if atomic:
            atomic_write_bytes(self.chunk_path(i), data)
        else:
            self.chunk_path(i).write_bytes(data)

    def write_chunk(self, i: int, block: np.ndarray) -> list[int]:
        """Write chunk ``i`` -> ``[nbytes, crc32]`` of its file."""
        data = self.encode(block)
        self.write_encoded(i, data)
        return checksum(data)

    def check_present(self, i: int, expected: list | None, alternatives=()) -> None:
        """Cheap check: chunk ``i`` exists with the recorded size (any of ``alternatives`` too)."""
        p = self.chunk_path(i)
        try:
            size = p.stat().st_size
        except FileNotFoundError:
            if self.missing_is_fill and expected is None:
                return
            raise DamagedStoreError(f"{self.root}: {self.describe(i)} is missing ({p})") from None
        sizes = {e[0] for e in (expected, *alternatives) if e is not None}
        if sizes and size not in sizes:
            raise DamagedStoreError(
                f"{self.root}: {self.describe(i)} has {size} bytes, the manifest says {sorted(sizes)} "
                "(truncated or damaged)"
            )

    def read_chunk(self, i: int, expected: list | None, alternatives=()) -> np.ndarray:
        """Chunk ``i`` as (chunk_rows, *row_shape), verified against the manifest before decoding."""
        p = self.chunk_path(i)
        try:
            data = p.read_bytes()
        except FileNotFoundError:
            if self.missing_is_fill and expected is None:
                fill = self.meta.get("fill_value") or 0
                return np.full((self.chunk_rows, *self.row_shape), fill, dtype=self.dtype)
            raise DamagedStoreError(f"{self.root}: {self.describe(i)} is missing ({p})") from None
        accepted = [e for e in (expected, *alternatives) if e is not None]
        if accepted and checksum(data) not in [list(e) for e in accepted]:
            got = checksum(data)
            zero = " (all zero bytes)" if data.count(0) == len(data) else ""
            raise DamagedStoreError(
                f"{self.root}: {self.describe(i)} is damaged{zero}: {got[0]} bytes with CRC-32 {got[1]:08x}, "
                f"the manifest says {accepted[0][0]} bytes with {accepted[0][1]:08x}"
            )
        n = self.chunk_rows * int(np.prod(self.row_shape, dtype=np.int64)) * self.dtype.itemsize
        try:
            raw = self._codec.decode(data) if self._codec is not None else data
            out = np.frombuffer(raw, dtype=self.dtype)
        except Exception as e:  # numcodecs raises RuntimeError/ValueError for corrupt input
            raise DamagedStoreError(f"{self.root}: {self.describe(i)} cannot be decompressed ({e})") from e
        if out.nbytes != n:
            raise DamagedStoreError(
                f"{self.root}: {self.describe(i)} decodes to {out.nbytes} bytes, expected {n}"
            )
        return out.reshape(self.chunk_rows, *self.row_shape)

    def read_rows(
        self, start: int, stop: int, manifest: list | None, pending: dict | None = None
    ) -> np.ndarray:
        """Rows ``[start, stop)`` (a new array), each chunk verified by ``manifest[i]`` when given."""
        out = np.empty((max(stop - start, 0), *self.row_shape), dtype=self.dtype)
        if stop <= start:
            return out
        pending = pending or {}
        c0, c1 = start // self.chunk_rows, (stop - 1) // self.chunk_rows
        for i in range(c0, c1 + 1):
            expected = manifest[i] if manifest is not None and i < len(manifest) else None
            if manifest is not None and expected is None:
                raise DamagedStoreError(f"{self.root}: the manifest has no entry for {self.describe(i)}")
            block = self.read_chunk(i, expected, [pending[str(i)]] if str(i) in pending else ())
            lo, hi = max(start, i * self.chunk_rows), min(stop, (i + 1) * self.chunk_rows)
            out[lo - start : hi - start] = block[lo - i * self.chunk_rows : hi - i * self.chunk_rows]
        return out
