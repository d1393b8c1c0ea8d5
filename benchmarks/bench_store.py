"""Episode-store costs of self-verification: writing (atomic and durable), opening, reading.

100 synthetic demonstrations of 21-31 pinches, 2048-point clouds (~2600 rows, 64 MB of clouds).
Compares PinchBot's verified read (CRC-32 of every chunk before decompressing it) with zarr's own
read of the same arrays (no checks), and the durable writer (one commit per episode, as
``pinchbot collect`` uses) with the atomic one. Prints seconds and ratios.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_store.py [--episodes 100]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from pinchbot.data.store import EpisodeStore, read_episodes, verify_store
from pinchbot.data.store_writer import EpisodeStoreWriter, write_episodes
from pinchbot.data.synthetic import synthetic_episode


def _time(fn, repeat: int = 3) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=100)
    args = ap.parse_args()
    eps = [synthetic_episode(21 + k % 11, n_points=2048, seed=k) for k in range(args.episodes)]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        atomic = _time(lambda: write_episodes(tmp / "a.zarr", eps), repeat=1)

        def durable():
            w = EpisodeStoreWriter(tmp / "d.zarr", plan={"episodes": len(eps)}, overwrite=True)
            for ep in eps:
                w.add(ep)
            w.finish()

        dur = _time(durable, repeat=1)
        path = tmp / "a.zarr"
        open_s = _time(lambda: EpisodeStore(path))
        ours = _time(lambda: read_episodes(path))
        verify = _time(lambda: verify_store(path))

        def zarr_read():
            import zarr

            root = zarr.open_group(str(path), mode="r")
            for k in ("point_cloud", "action", "action_valid", "state"):
                np.asarray(root[f"data/{k}"][:])

        plain = _time(zarr_read)
        rows = EpisodeStore(path)._rows
        print(f"{len(eps)} episodes, {rows} rows x 2048 points")
        print(f"write atomic {atomic:.2f} s, durable (commit per episode) {dur:.2f} s ({dur / atomic:.2f}x)")
        print(f"open (presence + size of every chunk) {open_s * 1000:.1f} ms")
        print(
            f"read all, CRC-verified {ours:.3f} s; zarr read, unchecked {plain:.3f} s ({ours / plain:.2f}x)"
        )
        print(f"dataset verify (CRC + decode + finite) {verify:.3f} s")


if __name__ == "__main__":
    main()
