"""The layout of an evaluation folder; every reader and writer goes through here.

::

    EVAL_DIR/
      eval.json                 what was evaluated ("format": "pinchbot-eval"): the episode source's
                                identity (a hash of a policy's weights, config and normaliser; or
                                "demonstrator") and the loop settings
      episodes/<goal>_run<r>.json   one finished episode's record (written last, atomically: it marks
                                    the episode finished)
      episodes/<goal>_run<r>.npz    its observed clouds and the goal (optional)
      summary.md, summary.csv   per-goal means, rebuilt from the episode records
      figures/                  PNGs
      goals/                    the goal demonstrations' cache (default; often shared between folders)

      superseded/<id>/          earlier results of a policy that was since retrained at the same path

A folder is claimed by the first evaluation that writes ``eval.json``; other settings are refused, a
retrained policy moves the old results aside and is evaluated afresh; more goals or runs may be added.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
from pathlib import Path

import numpy as np

from pinchbot.utils.io import atomic_write_bytes, atomic_write_json, read_json

META = "eval.json"
EVAL_FORMAT = "pinchbot-eval"  # eval.json's marker: this package wrote the folder
EPISODES = "episodes"
SUMMARY_MD = "summary.md"
SUMMARY_CSV = "summary.csv"
FIGURES = "figures"
GOAL_CACHE = "goals"
SUPERSEDED = "superseded"


def episode_paths(eval_dir: str | Path, name: str) -> tuple[Path, Path]:
    """(record JSON, clouds NPZ) of the episode called ``name`` (e.g. ``goal100mm_run0``)."""
    ep_dir = Path(eval_dir) / EPISODES
    return ep_dir / f"{name}.json", ep_dir / f"{name}.npz"


def clouds_path(eval_dir: str | Path, record: dict) -> Path | None:
    """The NPZ of a record's observed clouds, or None when the episode kept none."""
    name = record.get("clouds_file")
    return Path(eval_dir) / EPISODES / name if name else None


def read_record(path: str | Path) -> dict | None:
    """A finished episode's record, or None if the file is missing, partial or unreadable."""
    try:
        rec = read_json(path)
    except (OSError, ValueError):
        return None
    return rec if isinstance(rec, dict) and rec.get("complete") else None


def final_metrics(record: dict) -> dict:
    """An episode's final shape metrics against the goal (mm; ``pinchbot.metrics.compare_clouds``),
    of the clay itself: ``final_true`` (an oracle sample of the final clay) when the policy saw
    simulated cameras, else ``final``. Every table and report reads the final state through here,
    so camera and oracle evaluations, and the demonstrator, are compared on the same footing."""
    return record.get("final_true") or record["final"]


def write_episode(eval_dir: str | Path, name: str, record: dict, clouds=None, goal=None) -> dict:
    """Write an episode: its clouds first (when given), then the record that marks it finished."""
    json_path, npz_path = episode_paths(eval_dir, name)
    record = {**record, "complete": True, "clouds_file": None}
    if clouds is not None:
        buf = io.BytesIO()
        np.savez_compressed(buf, clouds=clouds, goal=goal)
        atomic_write_bytes(npz_path, buf.getvalue())
        record["clouds_file"] = npz_path.name
    atomic_write_json(json_path, record)
    return record


def load_episodes(eval_dir: str | Path, goal_cm: float | None = None) -> list[dict]:
    """Finished episode records of an evaluation folder (sorted by file name), optionally one goal.

    Each record gets ``_file`` (its JSON path)."""
    out = []
    for path in sorted((Path(eval_dir) / EPISODES).glob("*.json")):
        rec = read_record(path)
        if rec is None:
            continue
        if goal_cm is not None and abs(float(rec["goal_cm"]) - float(goal_cm)) > 1e-6:
            continue
        rec["_file"] = str(path)
        out.append(rec)
    return out


def claim(eval_dir: str | Path, fingerprint: dict) -> Path | None:
    """Record what this folder evaluates (``{"source": ..., "config": ...}``).

    Same settings but another source identity (the policy at the same path was retrained or replaced):
    the old results are moved to ``superseded/<old id>/`` (nothing is deleted) and the folder starts
    afresh; that folder is returned. Other settings are refused: they would mix incomparable episodes.
    """
    eval_dir = Path(eval_dir)
    meta = eval_dir / META
    if not meta.exists():
        atomic_write_json(meta, fingerprint)
        return None
    old = read_json(meta)
    if old == fingerprint:
        return None
    if not isinstance(old, dict) or old.get("config") != fingerprint.get("config"):
        raise ValueError(
            f"{eval_dir} holds an evaluation with other settings; use another --out to evaluate with these"
        )
    tag = hashlib.sha256(json.dumps(old.get("source"), sort_keys=True).encode()).hexdigest()[:12]
    aside = eval_dir / SUPERSEDED / tag
    aside.mkdir(parents=True, exist_ok=True)
    for name in (EPISODES, SUMMARY_MD, SUMMARY_CSV, FIGURES, META):
        if (eval_dir / name).exists():
            os.replace(eval_dir / name, aside / name)
    atomic_write_json(meta, fingerprint)
    return aside
