"""Issue 32, "nothing lost, nothing stale, round two": one writer per folder (an OS lock naming its holder),
``--overwrite`` only of what PinchBot wrote at every depth, verified weights, resumes that check what they
resume, one-line errors. Real processes where the case is about processes (a lock's holder, a killed
parent); everything else in this process, on tiny stores."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pinchbot.cli import main
from pinchbot.data.chunks import DamagedStoreError
from pinchbot.data.store import EpisodeStore, IncompleteStoreError, verify_store
from pinchbot.data.store_writer import EpisodeStoreWriter, write_episodes
from pinchbot.data.synthetic import synthetic_episode
from pinchbot.utils.lock import FolderBusyError, hold, holder, lock_path

REPO = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}

# Holds the locks of the folders named on its command line until its stdin closes.
_HOLDER = """
import sys
from pinchbot.utils.lock import hold
locks = [hold(p).acquire() for p in sys.argv[1:]]
print("held", flush=True)
sys.stdin.read()
"""


class Holder:
    """Another process holding the write locks of ``folders`` (a ``with`` block)."""

    def __init__(self, *folders):
        self.folders = [str(f) for f in folders]

    def __enter__(self):
        self.proc = subprocess.Popen(
            [sys.executable, "-c", _HOLDER, *self.folders],
            env=ENV,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        assert self.proc.stdout.readline().strip() == "held"
        return self.proc

    def __exit__(self, *exc):
        self.proc.stdin.close()
        self.proc.wait(timeout=30)
        return False


def _episodes(n=2, points=32):
    return [synthetic_episode(3, points, seed=s, diameter_m=0.08 + 0.01 * s) for s in range(n)]


def _files(path: Path) -> dict:
    return {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()}


# -- case 1: one writer at a time ------------------------------------------------------------------
def test_every_kind_of_writer_of_a_held_folder_is_refused_naming_the_folder_and_the_holders_pid(tmp_path):
    from pinchbot.eval.runner import EvalConfig, evaluate
    from pinchbot.pipeline.experiments import run_experiment
    from pinchbot.robot.record import record_demonstrations
    from pinchbot.robot.run import run_on_robot
    from pinchbot.sim.collect import collect_demonstrations
    from pinchbot.utils.training import TrainingRun

    store, run, ev, exp, rec = (tmp_path / n for n in ("s.zarr", "run", "eval", "exp", "rec.zarr"))
    write_episodes(store, _episodes())
    before = _files(store)
    with Holder(store, run, ev, exp, rec) as proc:
        pid = str(proc.pid)
        attempts = [
            (store, lambda: collect_demonstrations(store, 1, overwrite=True, progress=False)),
            (run, lambda: TrainingRun(run, cfg=None)),
            (ev, lambda: evaluate("demonstrator", ev, EvalConfig(goals_cm=(10,), runs=1), progress=False)),
            (ev, lambda: run_on_robot(None, None, None, None, ev, None)),  # `pinchbot run --out`
            (exp, lambda: run_experiment("table1", exp, budget="tiny")),
            (rec, lambda: record_demonstrations(None, None, rec, None, 0.06)),
        ]
        for folder, attempt in attempts:
            with pytest.raises(FolderBusyError) as e:
                attempt()
            assert str(folder) in str(e.value) and f"PID {pid}" in str(e.value), e.value
        assert holder(store) == proc.pid
    assert _files(store) == before  # --overwrite touched nothing
    assert not run.exists() and not ev.exists() and not exp.exists()
    assert holder(store) is None and not lock_path(store).exists()  # released, and no lock file left


def test_a_store_being_written_is_called_so_not_interrupted(tmp_path, capsys):
    empty, one = tmp_path / "empty.zarr", tmp_path / "one.zarr"
    EpisodeStoreWriter(empty, plan={"episodes": 2}).abort()
    w = EpisodeStoreWriter(one, plan={"episodes": 2})
    w.add(_episodes(1)[0])
    w.abort()  # a durable writer keeps what it committed
    for path in (empty, one):  # interrupted: said so, and before its first episode no "array missing"
        with pytest.raises(IncompleteStoreError, match="interrupted"):
            EpisodeStore(path, partial=True) if path == empty else EpisodeStore(path)
    with pytest.raises(IncompleteStoreError, match="no finished episode yet: 0 of 2"):
        EpisodeStore(empty, partial=True)
    with Holder(empty, one) as proc:
        for path in (empty, one):
            with pytest.raises(IncompleteStoreError, match=f"being written .*PID {proc.pid}"):
                EpisodeStore(path)
        assert main(["dataset", "info", str(one)]) == 0
        assert f"being written by another pinchbot process (PID {proc.pid})" in capsys.readouterr().out
        assert main(["dataset", "verify", str(one)]) == 0
        out = capsys.readouterr().out
        assert "being written" in out and "interrupted" not in out
        assert main(["dataset", "info", str(empty)]) == 2
        assert "being written" in capsys.readouterr().err


def test_collect_overwrite_during_a_collect_is_refused_and_the_store_ends_intact(tmp_path, capsys):
    """The issue's repro with the real command: a second `collect --overwrite` of a store being collected
    (tried several times while it runs) is refused with one line naming the holder; the first ends intact."""
    out = tmp_path / "ow.zarr"
    args = ["collect", "--episodes", "2", "--out", str(out), "--diameters-cm", "10", "--heights-cm", "6"]
    proc = subprocess.Popen([sys.executable, "-m", "pinchbot.cli", *args], env=ENV, stderr=subprocess.PIPE)
    refused = 0
    try:
        deadline = time.time() + 120
        while holder(out) is None and proc.poll() is None and time.time() < deadline:
            time.sleep(0.02)
        while proc.poll() is None and refused < 3:
            again = ["collect", "--episodes", "1", "--out", str(out), "--diameters-cm", "8", "--seed", "100"]
            rc = main([*again, "--overwrite"])
            err = capsys.readouterr().err
            if proc.poll() is not None and rc == 0:
                break  # the first one finished in between: nothing to test any more
            assert rc == 2 and f"PID {proc.pid}" in err and str(out) in err, err
            assert len(err.strip().splitlines()) == 1
            refused += 1
            time.sleep(0.3)
    finally:
        assert proc.wait(timeout=180) == 0, proc.stderr.read()
    assert refused >= 1
    r = verify_store(out)
    assert r["complete"] and r["episodes"] == 2


# -- case 2: --overwrite replaces only what PinchBot wrote, at every depth ------------------------
@pytest.mark.parametrize("where", ["data/mynotes.txt", "data/point_cloud/notes.txt", "meta/extra"])
def test_overwrite_refuses_a_store_holding_a_users_file_at_any_depth(tmp_path, where):
    store = tmp_path / "s.zarr"
    write_episodes(store, _episodes())
    (store / where).write_text("mine\n")
    with pytest.raises(ValueError, match=f"did not write.*{where}"):
        write_episodes(store, _episodes(1), overwrite=True)
    assert (store / where).read_text() == "mine\n"
    (store / where).unlink()
    write_episodes(store, _episodes(1), overwrite=True)  # only PinchBot's files: replaced
    assert len(EpisodeStore(store)) == 1


# -- case 8: a complete but damaged store is not "written" again ----------------------------------
def test_collecting_again_into_a_complete_but_damaged_store_says_damaged(tmp_path):
    store, plan = tmp_path / "s.zarr", {"episodes": 2, "seed": 0}
    with EpisodeStoreWriter(store, plan=plan) as w:
        for ep in _episodes():
            w.add(ep)
    chunk = store / "data" / "point_cloud" / "0.0.0"
    data = bytearray(chunk.read_bytes())
    data[len(data) // 2] ^= 0xFF
    chunk.write_bytes(bytes(data))
    with pytest.raises(DamagedStoreError, match="data/point_cloud chunk 0.0.0.*damaged.*--overwrite"):
        EpisodeStoreWriter(store, plan=plan)
    with EpisodeStoreWriter(store, plan=plan, overwrite=True) as w:  # --overwrite writes it afresh
        assert w.resumed == 0
        for ep in _episodes():
            w.add(ep)
    assert verify_store(store)["episodes"] == 2


def test_the_lock_is_reentrant_within_a_process_and_released_when_the_holder_dies(tmp_path):
    folder = tmp_path / "f"
    with hold(folder), hold(folder):  # a command writing one folder through two layers
        assert holder(folder) == os.getpid()
    assert holder(folder) is None
    proc = subprocess.Popen([sys.executable, "-c", _HOLDER, str(folder)], env=ENV, stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)  # fmt: skip
    assert proc.stdout.readline().strip() == "held"
    proc.kill()
    proc.wait(timeout=30)
    with hold(folder):  # the kernel dropped the dead holder's lock: nothing stale
        assert holder(folder) == os.getpid()
