"""Issue 12, data side: --overwrite never deletes a user's folder or the input, damaged stores are
errors naming the array and chunk, durable writes survive SIGKILL and resume to the same store,
and clouds in millimetres are refused."""

from __future__ import annotations

import json
import os
import shutil
import signal
import stat
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from pinchbot.data.chunks import DamagedStoreError
from pinchbot.data.legacy import LegacyFormatError, export_legacy, import_legacy
from pinchbot.data.store import EpisodeStore, IncompleteStoreError, read_episodes, verify_store
from pinchbot.data.store_writer import EpisodeStoreWriter, write_episodes
from pinchbot.data.synthetic import synthetic_episode
from pinchbot.utils.io import atomic_write_text, check_cloud_units, prepare_output

REPO = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
ARRAYS = [
    "data/point_cloud",
    "data/action",
    "data/action_valid",
    "data/state",
    "meta/episode_ends",
    "meta/seed",
]


@pytest.fixture(scope="module")
def episodes():
    return [synthetic_episode(n, n_points=64, seed=i) for i, n in enumerate((21, 26, 31))]


@pytest.fixture(scope="module")
def store(tmp_path_factory, episodes):
    return write_episodes(tmp_path_factory.mktemp("s") / "demo.zarr", episodes)


def _tree(path: Path) -> dict:
    return {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()}


# -- case 1: --overwrite ---------------------------------------------------------------------------
def test_overwrite_keeps_a_users_folder_and_only_replaces_a_store(tmp_path, episodes):
    user = tmp_path / "thesis"
    user.mkdir()
    (user / "chapter1.tex").write_text("months of work")
    before = _tree(user)
    with pytest.raises(ValueError, match="refusing to replace"):
        write_episodes(user, episodes[:1], overwrite=True)
    from pinchbot.sim.collect import collect_demonstrations  # durable writer: refused before simulating

    with pytest.raises(ValueError, match="refusing to replace"):
        collect_demonstrations(user, 1, overwrite=True, progress=False)
    assert _tree(user) == before
    # A store with a user's file put into it is not replaced either.
    s = write_episodes(tmp_path / "a.zarr", episodes[:1])
    (s / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match="notes.txt"):
        write_episodes(s, episodes[:2], overwrite=True)
    (s / "notes.txt").unlink()
    write_episodes(s, episodes[:2], overwrite=True)  # a PinchBot store is replaced
    assert len(EpisodeStore(s)) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.zarr", "thesis"]  # no .old / .tmp left


def test_regular_file_as_out_is_refused_and_leaves_no_stray_old(tmp_path, episodes):
    f = tmp_path / "data.zarr"
    f.write_text("not a store")
    with pytest.raises(ValueError, match="is a file"):
        write_episodes(f, episodes[:1], overwrite=True)
    assert f.read_text() == "not a store"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["data.zarr"]


def test_import_legacy_never_replaces_its_source(tmp_path, episodes):
    src = export_legacy(episodes[:2], tmp_path / "raw")
    before = _tree(src)
    for out in (src, src / "store.zarr", tmp_path):
        with pytest.raises(ValueError, match="input"):
            import_legacy(src, out, overwrite=True, n_points=64, log=None)
    assert _tree(src) == before
    import_legacy(src, tmp_path / "ok.zarr", n_points=64, log=None)
    assert len(EpisodeStore(tmp_path / "ok.zarr")) == 2


def test_prepare_output_recognises_its_marker(tmp_path):
    run = tmp_path / "run"
    atomic_write_text(run / "run.json", json.dumps({"format": "pinchbot-run"}))
    marker = ("run.json", {"format": "pinchbot-run"})
    assert prepare_output(run, overwrite=True, marker=marker) is True
    with pytest.raises(FileExistsError, match="--overwrite"):
        prepare_output(run, overwrite=False, marker=marker)
    atomic_write_text(run / "run.json", json.dumps({"format": "something-else"}))
    with pytest.raises(ValueError, match="does not mark it"):
        prepare_output(run, overwrite=True, marker=marker)
    assert prepare_output(tmp_path / "new", overwrite=False, marker=marker) is False


def test_atomic_writes_get_the_usual_file_mode(tmp_path, episodes):
    old = os.umask(0o022)
    try:
        atomic_write_text(tmp_path / "run.json", "{}")
        s = write_episodes(tmp_path / "s.zarr", episodes[:1])
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "run.json").stat().st_mode) == 0o644
    assert stat.S_IMODE(s.stat().st_mode) == 0o755
    assert stat.S_IMODE((s / "data/point_cloud/0.0.0").stat().st_mode) == 0o644


# -- cases 2, 3: damaged stores --------------------------------------------------------------------
def _damage(path: Path, array: str, how: str) -> str:
    meta = json.loads((path / array / ".zarray").read_text())
    key = ".".join(["0"] * len(meta["shape"]))
    chunk = path / array / key
    if how == "deleted":
        chunk.unlink()
    elif how == "truncated":
        chunk.write_bytes(chunk.read_bytes()[: max(1, chunk.stat().st_size // 2)])
    else:
        chunk.write_bytes(bytes(chunk.stat().st_size))
    return key


@pytest.mark.parametrize("array", ARRAYS)
@pytest.mark.parametrize("how", ["deleted", "truncated", "zero-filled"])
def test_a_damaged_chunk_in_any_array_is_an_error_naming_it(tmp_path, store, array, how):
    path = tmp_path / "copy.zarr"
    shutil.copytree(store, path)
    key = _damage(path, array, how)
    pattern = f"{array} chunk {key}"
    with pytest.raises(DamagedStoreError, match=pattern):
        read_episodes(path)  # what training reads
    with pytest.raises(DamagedStoreError, match=pattern):
        verify_store(path)
    if how != "zero-filled":  # a size change is caught when the store is opened
        with pytest.raises(DamagedStoreError, match=pattern):
            EpisodeStore(path)


def test_intact_store_verifies_and_reads_back(store, episodes):
    report = verify_store(store)
    assert report["complete"] and report["episodes"] == 3 and report["checksums"]
    back = read_episodes(store)
    assert all(np.array_equal(a.clouds, b.clouds) for a, b in zip(episodes, back))


def test_truncated_chunk_does_not_crash_a_forked_reader(tmp_path, store):
    path = tmp_path / "t.zarr"
    shutil.copytree(store, path)
    _damage(path, "data/point_cloud", "truncated")
    script = f"""
import os
from pinchbot.data.store import read_episodes
pid = os.fork()
try:
    read_episodes({str(path)!r})
except ValueError as e:
    print("refused:", e)
if pid:
    os.waitpid(pid, 0)
"""
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=ENV, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.count("refused:") == 2 and "data/point_cloud chunk 0.0.0" in out.stdout


# -- case 6: durable writes survive SIGKILL --------------------------------------------------------
_WRITER = textwrap.dedent("""
    import sys
    from pinchbot.data.store_writer import EpisodeStoreWriter
    from pinchbot.data.synthetic import synthetic_episode
    n = int(sys.argv[2])
    w = EpisodeStoreWriter(sys.argv[1], plan={"episodes": n, "what": "synthetic"})
    for k in range(w.resumed, n):
        w.add(synthetic_episode(5 + k % 7, n_points=256, seed=k))
    w.finish()
""")


def _arrays(path) -> dict:
    import zarr

    root = zarr.open_group(str(path), mode="r")
    return {k: root[k][:] for k in ARRAYS + ["meta/initial_height_m", "meta/goal_diameter_m"]}


def _committed(path: Path) -> int:
    try:
        return int(json.loads((path / ".zattrs").read_text()).get("n_episodes", 0))
    except (OSError, ValueError):
        return 0


def test_durable_writer_killed_at_random_points_resumes_to_the_same_store(tmp_path):
    n = 60
    ref, out = tmp_path / "ref.zarr", tmp_path / "out.zarr"
    subprocess.run([sys.executable, "-c", _WRITER, str(ref), str(n)], check=True, env=ENV, timeout=120)
    rng = np.random.default_rng(12)
    targets = sorted(rng.choice(np.arange(2, n - 5), size=4, replace=False))
    seen = []
    for target in targets:  # kill once `target` episodes are committed, a random few ms later
        proc = subprocess.Popen([sys.executable, "-c", _WRITER, str(out), str(n)], env=ENV)
        while proc.poll() is None and _committed(out) < target:
            time.sleep(0.005)
        time.sleep(float(rng.uniform(0.0, 0.03)))
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
        assert proc.returncode == -signal.SIGKILL, "the writer finished before it was killed"
        partial = EpisodeStore(out, partial=True)  # readable up to the last finished episode
        seen.append(len(partial))
        for k in range(len(partial)):
            assert partial.episode(k).length == 5 + k % 7
        verify_store(out)
    subprocess.run([sys.executable, "-c", _WRITER, str(out), str(n)], check=True, env=ENV, timeout=120)
    assert all(t <= s < n for t, s in zip(targets, seen)), (targets, seen)
    a, b = _arrays(ref), _arrays(out)
    assert all(np.array_equal(a[k], b[k]) for k in a)
    assert EpisodeStore(out).attrs["chunks"] == EpisodeStore(ref).attrs["chunks"]
    assert not [p for p in out.rglob("*.tmp")]


def test_sigkilled_collect_keeps_finished_episodes_and_resumes_to_the_same_store(tmp_path):
    from pinchbot.sim.collect import collect_demonstrations

    args = ["collect", "--episodes", "2", "--diameters-cm", "8", "--heights-cm", "5", "--seed", "4"]
    out = tmp_path / "demos.zarr"
    proc = subprocess.Popen(
        [sys.executable, "-m", "pinchbot.cli", *args, "--out", str(out)],
        env=ENV,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.time() + 120
        while time.time() < deadline and proc.poll() is None:
            attrs = json.loads((out / ".zattrs").read_text()) if (out / ".zattrs").exists() else {}
            if attrs.get("n_episodes", 0) >= 1:
                break
            time.sleep(0.05)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL, "collect finished before it could be killed"
    partial = EpisodeStore(out, partial=True)
    assert len(partial) == 1 and not partial.complete
    with pytest.raises(IncompleteStoreError, match="resume"):
        EpisodeStore(out)  # training refuses it
    ref = collect_demonstrations(tmp_path / "ref.zarr", 2, 4, [0.08], [0.05], progress=False)
    assert np.array_equal(partial.episode(0).clouds, EpisodeStore(ref).episode(0).clouds)
    collect_demonstrations(out, 2, 4, [0.08], [0.05], progress=False)  # the same command again
    a, b = _arrays(ref), _arrays(out)
    assert all(np.array_equal(a[k], b[k]) for k in a)


# -- case 7: units ---------------------------------------------------------------------------------
def test_millimetre_clouds_are_refused_saying_millimetres(tmp_path, episodes):
    from pinchbot.sim.env import PinchPotEnv

    cloud_m = episodes[0].clouds[-1].astype(np.float64)
    check_cloud_units(cloud_m, "goal", in_workspace=True)  # metres pass
    with pytest.raises(ValueError, match="millimetres"):
        check_cloud_units(cloud_m * 1000, "goal")
    with pytest.raises(ValueError, match="centimetres"):
        check_cloud_units(cloud_m * 100, "goal")
    with pytest.raises(ValueError, match="outside the workspace"):
        check_cloud_units(cloud_m - cloud_m.mean(0), "goal", in_workspace=True)
    with pytest.raises(ValueError, match="millimetres"):
        PinchPotEnv(n_points=64).reset(seed=0, options={"goal_cloud": cloud_m * 1000})
    mm = episodes[0]
    mm_ep = type(mm)(mm.clouds * 1000, mm.actions, mm.initial_height_m, mm.goal_diameter_m)
    src = export_legacy([mm_ep], tmp_path / "raw_mm", with_meta=False)
    with pytest.raises(LegacyFormatError, match="millimetres"):
        import_legacy(src, tmp_path / "mm.zarr", n_points=64, log=None)
    assert not (tmp_path / "mm.zarr").exists()


def test_emd_refuses_clouds_above_its_size_cap_with_a_message():
    from pinchbot import metrics

    big = np.zeros((metrics.EMD_MAX_POINTS + 1, 3))
    with pytest.raises(ValueError, match="subsample"):
        metrics.earth_movers_distance(big, big)


def test_durable_overwrite_keeps_the_old_store_aside_until_the_new_one_is_complete(tmp_path, episodes):
    path = write_episodes(tmp_path / "s.zarr", episodes[:1])
    w = EpisodeStoreWriter(path, overwrite=True, plan={"episodes": 2})
    w.add(episodes[1])
    assert len(EpisodeStore(tmp_path / ".s.zarr.old")) == 1  # the old store, intact
    assert len(EpisodeStore(path, partial=True)) == 1 and not EpisodeStore(path, partial=True).complete
    w.add(episodes[2])
    w.finish()
    assert len(EpisodeStore(path)) == 2 and sorted(p.name for p in tmp_path.iterdir()) == ["s.zarr"]


def test_version_1_stores_without_checksums_still_open_and_missing_chunks_are_errors(
    tmp_path, store, episodes
):
    path = tmp_path / "v1.zarr"
    shutil.copytree(store, path)
    rec = json.loads((path / ".zattrs").read_text())
    for k in ("chunks", "rows", "episodes"):
        rec.pop(k)
    rec["version"] = 1
    (path / ".zattrs").write_text(json.dumps(rec))
    (path / "meta/source_code/0").unlink()  # zarr's writer skips all-fill chunks (all "sim")
    back = read_episodes(path)
    assert [e.source for e in back] == ["sim"] * 3 and np.array_equal(back[2].actions, episodes[2].actions)
    (path / "data/state/0.0").unlink()
    with pytest.raises(DamagedStoreError, match="data/state chunk 0.0"):
        EpisodeStore(path)
