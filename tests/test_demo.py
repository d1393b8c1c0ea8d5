"""``pinchbot demo --quick`` end to end, and an interrupted demo resumes instead of starting over."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np

from pinchbot.pipeline.demo import run_demo


def _mtimes(root):
    return {str(p.relative_to(root)): p.stat().st_mtime_ns for p in sorted(root.rglob("*")) if p.is_file()}


def test_quick_demo_runs_every_stage_and_a_rerun_reuses_what_was_finished(tmp_path):
    out = tmp_path / "demo"
    first = run_demo(out, quick=True)
    assert (out / "report.md").exists() and first["figures"]
    # report.html beside it: a 3D view of every policy episode (opened in a browser in test_eval_runner)
    html = (out / "report.html").read_text()
    assert (
        first["report_html"] == str(out / "report.html") and "report.html" in (out / "report.md").read_text()
    )
    assert html.count('<section class="episode"') == sum(len(r["policy_files"]) for r in first["rows"])
    assert all(Path(p).exists() for p in first["figures"])
    table = first["table_markdown"]
    assert table.count("\n") >= 2 and "policy CD" in table
    assert json.loads((out / "summary.json").read_text())["episodes"] == first["episodes"]
    # The default demo sees the cameras; its final distances are those of the clay itself.
    assert first["observation"] == "cameras" and (out / "observation.txt").read_text() == "cameras\n"
    for row in first["rows"]:
        recs = [json.loads(Path(f).read_text()) for f in row["policy_files"]]
        assert all("final_true" in r for r in recs)
        assert row["policy_cd_mm"] == np.mean([r["final_true"]["cd_mm"] for r in recs])

    # Interrupted during the policy's evaluation: its episodes and the report are gone, the rest (the
    # demonstrator's evaluation included) was finished.
    # (The demonstrator's summary.md/csv are rewritten from its kept episode files.)
    kept = {d: _mtimes(out / d) for d in ("data", "pretrain", "runs", "goals", "evals/demonstrator/episodes")}
    (policy_eval,) = [p for p in (out / "evals").iterdir() if p.name != "demonstrator"]
    shutil.rmtree(policy_eval)
    (out / "report.md").unlink()
    second = run_demo(out, quick=True)
    for d, before in kept.items():
        assert _mtimes(out / d) == before, f"{d}/ was redone"
    # Same seeds, same episodes: the re-evaluated table is the one of the first run.
    assert second["table_markdown"] == table
    assert (out / "report.md").exists()
