"""A per-step journal: what a killed or interrupted run leaves behind, one finished step per file pair.

``folder/step_007.npz`` (arrays: the cloud after the step, camera frames, a simulator snapshot) is
written first and ``folder/step_007.json`` (the step's record) last, both atomically, so a step is
done exactly when its JSON exists: a kill at any moment leaves every earlier step complete and
readable, and nothing half-written that a reader would take for a step. ``meta.json`` holds what the
episode is (goal, seeds, settings), so a resumed run can refuse a mismatch.
"""

from __future__ import annotations

import io
import json
import re
from pathlib import Path

import numpy as np

from pinchbot.utils.io import atomic_write_bytes, atomic_write_json

_STEP = re.compile(r"^step_(\d{3,})\.json$")


class StepJournal:
    """Steps of one episode in ``folder`` (created on the first write)."""

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)

    def _paths(self, k: int) -> tuple[Path, Path]:
        return self.folder / f"step_{k:03d}.json", self.folder / f"step_{k:03d}.npz"

    def __len__(self) -> int:
        return len(self.entries())

    def append(self, record: dict, arrays: dict | None = None) -> int:
        """Write the next step (arrays first, record last); returns its index."""
        k = len(self)
        json_path, npz_path = self._paths(k)
        if arrays:
            buf = io.BytesIO()
            np.savez_compressed(buf, **{n: np.asarray(v) for n, v in arrays.items()})
            atomic_write_bytes(npz_path, buf.getvalue())
        atomic_write_json(json_path, {**record, "index": k, "arrays": sorted(arrays or {})})
        return k

    def entries(self) -> list[dict]:
        """The finished steps in order (a gap ends the list: later files are not trusted)."""
        if not self.folder.is_dir():
            return []
        found = {}
        for p in self.folder.iterdir():
            m = _STEP.match(p.name)
            if m:
                found[int(m.group(1))] = p
        out = []
        for k in range(len(found)):
            if k not in found:
                break
            try:
                out.append(json.loads(found[k].read_text()))
            except (OSError, ValueError):
                break
        return out

    def arrays(self, k: int) -> dict:
        """The arrays of step ``k`` ({} if it stored none)."""
        path = self._paths(k)[1]
        if not path.exists():
            return {}
        with np.load(path, allow_pickle=False) as z:
            return {n: z[n] for n in z.files}

    def drop_last(self) -> dict | None:
        """Remove the last step (its record first, so a kill leaves it either whole or gone)."""
        n = len(self)
        if n == 0:
            return None
        json_path, npz_path = self._paths(n - 1)
        rec = json.loads(json_path.read_text())
        json_path.unlink()
        npz_path.unlink(missing_ok=True)
        return rec

    def read_meta(self) -> dict | None:
        path = self.folder / "meta.json"
        return json.loads(path.read_text()) if path.exists() else None

    def write_meta(self, meta: dict) -> None:
        atomic_write_json(self.folder / "meta.json", meta)

    def write_array(self, name: str, value) -> None:
        buf = io.BytesIO()
        np.save(buf, np.asarray(value), allow_pickle=False)
        atomic_write_bytes(self.folder / f"{name}.npy", buf.getvalue())

    def read_array(self, name: str) -> np.ndarray | None:
        path = self.folder / f"{name}.npy"
        return np.load(path, allow_pickle=False) if path.exists() else None
