"""Issue 12, CLI side: every listed bad input is one line on stderr with exit status 2 (no
traceback, the real CLI in a subprocess), --debug shows the traceback, a closed pipe is quiet."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pinchbot.data.legacy import export_legacy
from pinchbot.data.store_writer import write_episodes
from pinchbot.data.synthetic import synthetic_episode

REPO = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}


def pinchbot(*args, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "pinchbot.cli", *map(str, args)],
        capture_output=True,
        text=True,
        env=ENV,
        cwd=cwd,
        timeout=120,
    )


def assert_one_line_error(out: subprocess.CompletedProcess, *words: str) -> None:
    assert "Traceback" not in out.stderr, out.stderr
    assert out.returncode == 2, (out.returncode, out.stderr)
    lines = [ln for ln in out.stderr.splitlines() if "error:" in ln]
    assert len(lines) == 1, out.stderr
    for w in words:
        assert w in lines[0], (w, lines[0])


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    eps = [synthetic_episode(n, n_points=64, seed=i) for i, n in enumerate((21, 24))]
    return write_episodes(tmp_path_factory.mktemp("cli") / "demo.zarr", eps)


COLLECT = ["collect", "--episodes", "1", "--diameters-cm", "8", "--heights-cm", "5"]


def test_existing_impossible_and_unwritable_out_are_one_line_errors(tmp_path, store):
    assert_one_line_error(pinchbot(*COLLECT, "--out", store), "already exists", "--overwrite")
    (tmp_path / "file.txt").write_text("x")
    assert_one_line_error(pinchbot(*COLLECT, "--out", tmp_path / "file.txt" / "x.zarr"), "file.txt")
    for impossible in ("/sys/pinchbot_test.zarr", "/proc/pinchbot_test.zarr"):  # read-only, no dirs
        if Path(impossible).parent.is_dir():
            assert_one_line_error(pinchbot(*COLLECT, "--out", impossible), "cannot create pinchbot_test.zarr")
    user = tmp_path / "mine"
    user.mkdir()
    (user / "notes.txt").write_text("keep me")
    assert_one_line_error(pinchbot(*COLLECT, "--out", user, "--overwrite"), "refusing to replace")
    assert (user / "notes.txt").read_text() == "keep me"


def test_import_legacy_onto_its_source_and_malformed_meta_are_one_line_errors(tmp_path):
    src = export_legacy([synthetic_episode(5, n_points=64, seed=0)], tmp_path / "raw")
    files = sorted(p.name for p in (src / "Trajectory0").iterdir())
    out = pinchbot("import-legacy", src, "--out", src, "--overwrite", "--n-points", "64")
    assert_one_line_error(out, "input")
    assert sorted(p.name for p in (src / "Trajectory0").iterdir()) == files
    (src / "Trajectory0" / "pinchbot_meta.json").write_text("{}")
    out = pinchbot("import-legacy", src, "--out", tmp_path / "s.zarr", "--n-points", "64")
    assert_one_line_error(out, "pinchbot_meta.json", "initial_height_m")


@pytest.mark.parametrize(
    "extra, words",
    [
        (["--diameters-cm", ","], ["--diameters-cm", "at least one number"]),
        (["--heights", " , "], ["--heights-cm"]),
        (["--heights-cm", "6,0.07"], ["--heights-cm", "0.07", "look like metres"]),
        (["--diameters-cm", "ten"], ["--diameters-cm", "comma-separated numbers in cm"]),
        (["--workers", "0"], ["--workers must be >= 1"]),
        (["--workers", "-2"], ["--workers must be >= 1"]),
    ],
)
def test_collect_refuses_empty_lists_and_bad_worker_counts(tmp_path, extra, words):
    out = pinchbot("collect", "--episodes", "1", "--out", tmp_path / "x.zarr", *extra)
    assert_one_line_error(out, *words)
    assert not (tmp_path / "x.zarr").exists()


def test_cloud_files_bad_format_units_and_open3d_noise(tmp_path):
    rng = np.random.default_rng(0)
    cloud = np.array([0.63, 0.0, 0.12]) + 0.03 * rng.normal(size=(200, 3))
    np.save(tmp_path / "a.npy", cloud)
    np.save(tmp_path / "mm.npy", cloud * 1000)
    (tmp_path / "text.npy").write_text("0.1 0.2 0.3\n")
    (tmp_path / "garbage.ply").write_bytes(b"\x00\x01 this is not a ply file")
    header = f"ply\nformat ascii 1.0\nelement vertex {len(cloud)}\nproperty float x\nproperty float y\n"
    body = "\n".join(" ".join(f"{v:.6f}" for v in p) for p in cloud)
    (tmp_path / "b.ply").write_text(header + "property float z\nend_header\n" + body + "\n")
    assert_one_line_error(
        pinchbot("metrics", tmp_path / "a.npy", tmp_path / "text.npy"), "not a numpy array file"
    )
    assert_one_line_error(
        pinchbot("metrics", tmp_path / "a.npy", tmp_path / "garbage.ply"), "not a valid PLY"
    )
    assert_one_line_error(pinchbot("metrics", tmp_path / "a.npy", tmp_path / "mm.npy"), "millimetres")
    ok = pinchbot("metrics", tmp_path / "a.npy", tmp_path / "b.ply")
    assert ok.returncode == 0, ok.stderr
    assert json.loads(ok.stdout)["cd_mm"] < 1e-3  # stdout is pure JSON: no Open3D lines in it


def test_damaged_store_is_a_one_line_error_for_every_reader(tmp_path, store):
    path = tmp_path / "d.zarr"
    shutil.copytree(store, path)
    chunk = path / "data/point_cloud/0.0.0"
    chunk.write_bytes(chunk.read_bytes()[:100])
    for args in (["dataset", "verify", path], ["dataset", "show", path], ["dataset", "info", path]):
        assert_one_line_error(pinchbot(*args), "data/point_cloud chunk 0.0.0")
    ok = pinchbot("dataset", "verify", store)
    assert ok.returncode == 0 and "OK" in ok.stdout


def test_debug_shows_the_traceback_of_an_expected_error(tmp_path):
    out = pinchbot("--debug", "collect", "--episodes", "1", "--out", tmp_path / "x.zarr", "--workers", "0")
    assert out.returncode == 2 and "Traceback" in out.stderr and "--workers must be >= 1" in out.stderr


def test_closed_output_pipe_ends_quietly(store):
    proc = subprocess.Popen(
        [sys.executable, "-m", "pinchbot.cli", "dataset", "info", str(store), "--json"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=ENV,
    )
    proc.stdout.close()  # like `| head` exiting before pinchbot writes
    err = proc.stderr.read().decode()
    proc.wait(timeout=60)
    assert "Traceback" not in err and "BrokenPipe" not in err, err
    assert proc.returncode == 141


def test_unavailable_or_unknown_devices_are_value_errors():
    import torch

    from pinchbot.policy.loading import load_policy
    from pinchbot.utils.device import resolve_device

    assert resolve_device("cpu") == "cpu" and resolve_device("auto") in ("cpu", "cuda", "mps")
    with pytest.raises(ValueError, match="unknown device"):
        resolve_device("tpu")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="CUDA is not available"):
            resolve_device("cuda")
        with pytest.raises(ValueError, match="CUDA is not available"):
            load_policy("any_run", device="cuda")
