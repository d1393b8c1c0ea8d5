"""Issue 32, "nothing lost, nothing stale, round two": one writer per folder (an OS lock naming its holder),
``--overwrite`` only of what PinchBot wrote at every depth, verified weights, resumes that check what they
resume, one-line errors. Real processes where the case is about processes (a lock's holder, a killed
parent); everything else in this process, on tiny stores."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from processes import sigkill_and_survivors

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


# -- a tiny trained policy, for the cases about what a run loads and resumes ----------------------
@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    from tiny_configs import tiny_oracle_run

    return tiny_oracle_run(tmp_path_factory.mktemp("policy"))


def _copy_run(run: Path, dst: Path) -> Path:
    import shutil

    shutil.copytree(run, dst)
    return dst


# -- case 9: weights verified at load -------------------------------------------------------------
def test_a_weight_file_with_a_zeroed_block_is_an_error_naming_it(tiny_run, tmp_path):
    from pinchbot.policy.loading import load_policy
    from pinchbot.utils.checkpoint import DamagedWeightsError, load_weights, read_weights_manifest

    run = _copy_run(tiny_run, tmp_path / "run")
    assert {"ema.safetensors", "model.safetensors"} <= set(read_weights_manifest(run))
    assert "state.safetensors" in read_weights_manifest(run / "checkpoint")
    load_policy(run)  # intact
    ema = run / "ema.safetensors"
    data = bytearray(ema.read_bytes())
    mid = len(data) // 2
    data[mid : mid + 256] = bytes(256)  # same size, a block of zeros in the tensors
    ema.write_bytes(bytes(data))
    with pytest.raises(DamagedWeightsError, match=r"ema\.safetensors: damaged: its SHA-256"):
        load_policy(run)
    ckpt = run / "checkpoint" / "model.safetensors"
    with open(ckpt, "r+b") as f:  # truncated: the size says so before any hashing
        f.truncate(ckpt.stat().st_size - 10)
    with pytest.raises(DamagedWeightsError, match=r"checkpoint/model\.safetensors: damaged: it has"):
        load_weights(ckpt)


def test_a_rewritten_weight_file_verifies_and_a_damaged_tail_is_named(tmp_path):
    import torch

    from pinchbot.utils.checkpoint import load_weights, save_weights

    path = tmp_path / "w.safetensors"
    save_weights(path, {"a": torch.zeros(64)})
    save_weights(path, {"a": torch.ones(64)})  # the manifest follows the file
    assert torch.equal(load_weights(path)[0]["a"], torch.ones(64))
    data = bytearray(path.read_bytes())
    data[-8:] = bytes(8)
    path.write_bytes(bytes(data))
    with pytest.raises(ValueError, match="w.safetensors: damaged"):
        load_weights(path)


# -- case 3: `pinchbot run` keyed like `pinchbot eval` --------------------------------------------
def test_pinchbot_run_refuses_a_finished_record_of_other_settings(tiny_run, tmp_path, capsys):
    import torch

    out, cache = tmp_path / "run", tmp_path / "goals"
    args = ["run", "--robot", "sim", "--policy", str(tiny_run), "--goal", "9", "--max-actions", "1"]
    args += ["--out", str(out), "--goal-cache", str(cache)]
    threads = torch.get_num_threads()
    try:
        assert main([*args, "--dry-run"]) == 0
        first = capsys.readouterr().out
        assert main([*args, "--dry-run"]) == 0  # the same command: the finished record
        assert capsys.readouterr().out.splitlines()[-1] == first.splitlines()[-1]
        for extra, word in ([[], "dry_run: True -> False"], [["--dry-run", "--no-projection"], "rollout"]):
            assert main([*args, *extra]) == 2
            err = capsys.readouterr().err
            assert "other settings" in err and word in err and len(err.strip().splitlines()) == 1, err
        retrained = _copy_run(tiny_run, tmp_path / "retrained")
        from pinchbot.utils.checkpoint import load_weights, save_weights

        tensors, meta = load_weights(retrained / "ema.safetensors")
        save_weights(retrained / "ema.safetensors", {k: v + 1e-3 for k, v in tensors.items()}, meta)
        other = [a if a != str(tiny_run) else str(retrained) for a in args]
        assert main([*other, "--dry-run"]) == 2
        assert "policy" in capsys.readouterr().err
    finally:
        torch.set_num_threads(threads)


# -- case 4: a resumed simulated episode equals the uninterrupted one ------------------------------
def test_an_interrupted_simulated_run_restarts_and_ends_bit_identical(tiny_run, tmp_path):
    from pinchbot.control.rollout import RolloutConfig
    from pinchbot.eval import eval_dir
    from pinchbot.policy.loading import load_policy
    from pinchbot.robot.config import load_robot_config
    from pinchbot.robot.run import EpisodeSpec, run_on_robot
    from pinchbot.robot.sim_backend import SimRobot
    from pinchbot.robot.sources import SimOracleSource

    class InterruptedArm(SimRobot):
        def execute(self, waypoints, on_segment=None):
            if self.world.n_pinches == 1 and any(w.phase == "approach" for w in waypoints):
                raise KeyboardInterrupt  # Ctrl-C before the second pinch
            super().execute(waypoints, on_segment)

    goal = synthetic_episode(1, 512, seed=5, diameter_m=0.09).clouds[-1]
    spec = EpisodeSpec("ep", goal, 0.06, env_seed=3, policy_seed=3)
    cfg = RolloutConfig(max_actions=2, gamma_threshold=0.999)
    said = []

    def episode(robot_cls, out):
        robot = robot_cls(load_robot_config("robot-sim"))
        policy = load_policy(tiny_run)
        source = SimOracleSource(n_points=512)  # the policy's size: a quick final EMD
        return run_on_robot(robot, source, policy, spec, out, eval_dir, cfg, say=said.append)

    straight = episode(SimRobot, tmp_path / "straight")
    assert straight["n_actions"] >= 2  # else there is nothing to interrupt after pinch 1
    with pytest.raises(KeyboardInterrupt):
        episode(InterruptedArm, tmp_path / "killed")
    resumed = episode(SimRobot, tmp_path / "killed")
    assert resumed["restarted_after"] == [1] and "restarting the simulated episode" in said[0]
    volatile = (
        "wall_time_s",
        "planning_time_s",
        "execution_time_s",
        "journal",
        "restarted_after",
        "timings_s",
    )

    def strip(x):
        if isinstance(x, dict):
            return {k: strip(v) for k, v in x.items() if k not in volatile}
        return [strip(v) for v in x] if isinstance(x, list) else x

    assert strip(straight) == strip(resumed)
    with (
        np.load(tmp_path / "straight/episodes/ep.npz") as a,
        np.load(tmp_path / "killed/episodes/ep.npz") as b,
    ):
        np.testing.assert_array_equal(a["clouds"], b["clouds"])


# -- case 5: steering resumes only on the base it started from ------------------------------------
def test_steering_refuses_to_resume_on_a_retrained_base(tiny_run, tmp_path):
    from pinchbot.steer.train import _copy_base
    from pinchbot.utils.checkpoint import load_weights, save_weights

    base = _copy_run(tiny_run, tmp_path / "base")
    out = tmp_path / "steer"
    out.mkdir()
    first = _copy_base(base, out)
    assert _copy_base(base, out) == first  # the same base: resumes
    load_weights(out / "ema.safetensors")  # the copy verifies itself
    tensors, meta = load_weights(base / "ema.safetensors")
    save_weights(base / "ema.safetensors", {k: v * 0.5 for k, v in tensors.items()}, meta)  # retrained
    with pytest.raises(ValueError, match="steers another version of .*ema.safetensors changed"):
        _copy_base(base, out)


# -- case 6: camera evaluations keyed on the rig's content ----------------------------------------
def test_camera_evaluations_are_keyed_on_the_rigs_content_not_its_path(tmp_path):
    import yaml

    from pinchbot.eval.runner import EvalConfig
    from pinchbot.eval.sources import DemonstratorSource
    from pinchbot.perception.rig import DEFAULT_RIG_PATH

    a, b = tmp_path / "a.yaml", tmp_path / "b.yaml"
    text = Path(DEFAULT_RIG_PATH).read_text()
    a.write_text(text)
    b.write_text(text)

    def key(rig):
        return EvalConfig(observation="cameras", rig=str(rig)).fingerprint(DemonstratorSource())

    assert key(a) == key(b)  # same rig at another path
    doc = yaml.safe_load(text)
    doc["cameras"][0]["fx"] = float(doc["cameras"][0]["fx"]) + 5.0
    b.write_text(yaml.safe_dump(doc))
    assert key(a) != key(b)  # an edited rig is another rig


# -- case 7: experiment folders record their budget -----------------------------------------------
def test_an_experiment_folder_refuses_another_budget(tmp_path):
    from dataclasses import replace

    from pinchbot.pipeline.budgets import BUDGETS
    from pinchbot.pipeline.experiments import Experiment

    Experiment(tmp_path / "exp", BUDGETS["tiny"])
    Experiment(tmp_path / "exp", replace(BUDGETS["tiny"], goals_cm=(9.0,), device="cpu"))  # evaluation only
    with pytest.raises(ValueError, match="holds results of the tiny budget, not small.*n_demos"):
        Experiment(tmp_path / "exp", BUDGETS["small"])


# -- case 11: children die with their parent ------------------------------------------------------
def test_a_sigkilled_parent_leaves_no_worker_and_no_resource_tracker(tmp_path):
    psutil = pytest.importorskip("psutil")
    script = "import time\nfrom pinchbot.utils.executor import LocalExecutor\n"
    script += "list(LocalExecutor(2).map(time.sleep, [60, 60]))\n"
    proc = subprocess.Popen([sys.executable, "-c", script], env=ENV)
    children = []
    try:
        deadline = time.time() + 60
        while time.time() < deadline and len(children) < 3:  # the resource tracker and two workers
            children = psutil.Process(proc.pid).children(recursive=True)
            time.sleep(0.1)
        assert len(children) >= 3, children
        time.sleep(1.0)  # the workers past their start-up (where the parent-death signal is set)
    finally:
        assert not sigkill_and_survivors(proc, children, wait_s=15)


# -- cases 10, 12-16: one line each ---------------------------------------------------------------
def test_config_and_run_files_that_are_not_what_they_claim_are_one_line_errors_naming_them(
    tiny_run, tmp_path
):
    from pinchbot.config import ConfigError, load_config
    from pinchbot.policy.loading import load_policy
    from pinchbot.policy.train import TrainConfig

    for name, content in [
        ("syntax.yaml", b"train: {steps: [1, 2\n"),
        ("tag.yaml", b"train: !!python/object/apply:os.system ['echo owned']\n"),
        ("bytes.yaml", bytes(range(256)) * 4),
    ]:
        (tmp_path / name).write_bytes(content)
        with pytest.raises(ConfigError, match=f"{name}: not valid YAML"):
            load_config(TrainConfig, str(tmp_path / name))
    run = _copy_run(tiny_run, tmp_path / "run")
    (run / "normalizer.json").write_text('{"action": [1, 2')
    with pytest.raises(ValueError, match="normalizer.json: not a valid normaliser file"):
        load_policy(run)
    (run / "policy.yaml").write_text("!!python/object:os.system {}\n")
    with pytest.raises(ValueError, match="policy.yaml: not valid YAML"):
        load_policy(run)


def test_bad_command_line_values_are_refused_before_any_work(tmp_path, capsys, monkeypatch):
    from pinchbot.cli import _expected

    for args in (
        ["experiment", "table1", "--out", str(tmp_path / "x"), "--jobs", "0"],
        ["experiment", "table1", "--out", str(tmp_path / "x"), "--jobs", "-3"],
        ["experiment", "table1", "--out", str(tmp_path / "x"), "--workers", "0"],
        [
            "record",
            "--robot",
            "sim",
            "--hand",
            "scripted",
            "--out",
            str(tmp_path / "r.zarr"),
            "--max-pinches",
            "0",
        ],
        [
            "record",
            "--robot",
            "sim",
            "--hand",
            "scripted",
            "--out",
            str(tmp_path / "r.zarr"),
            "--max-pinches",
            "-1",
        ],
    ):
        monkeypatch.setenv("PINCHBOT_DEBUG", "false")  # "false" is not "on"
        assert main(args) == 2
        out, err = capsys.readouterr()
        assert "must be >= 1" in err and "Traceback" not in err and not out.strip(), (args, out, err)
    assert not (tmp_path / "x").exists() and not (tmp_path / "r.zarr").exists()
    # a missing extra (steer without [rl], --executor ray without [ray]) is one line, its message kept
    assert _expected(ImportError("pinchbot steer needs Stable-Baselines3: pip install 'pinchbot[rl]'"))
    assert not _expected(ImportError("No module named 'pinchbot.nothing'"))  # a bug keeps its traceback


def test_record_at_the_end_of_input_is_a_sentence_not_eoferror(monkeypatch):
    import io

    from pinchbot.robot.record import KeyboardPrompter

    monkeypatch.setattr(sys, "stdin", io.StringIO(""))
    with pytest.raises(ValueError, match="end of input .* run the same command again"):
        KeyboardPrompter().ask("pinch", "next?", "nuea", 0, 0)


def test_a_damaged_goal_cache_file_is_rebuilt(tmp_path):
    from pinchbot.eval.goals import demonstration

    ep = demonstration(0.06, 9.0, 11, tmp_path)
    (path,) = tmp_path.glob("*.npz")
    data = bytearray(path.read_bytes())
    data[len(data) // 2 : len(data) // 2 + 64] = bytes(64)
    path.write_bytes(bytes(data))
    again = demonstration(0.06, 9.0, 11, tmp_path)
    np.testing.assert_array_equal(again.clouds, ep.clouds)
    np.testing.assert_array_equal(demonstration(0.06, 9.0, 11, tmp_path).actions, ep.actions)  # rewritten


def test_a_file_size_limit_during_import_is_disk_full_and_the_same_command_resumes(tmp_path, capsys):
    import resource

    from pinchbot.data.legacy import export_legacy

    src = export_legacy([synthetic_episode(4, 2048, seed=s) for s in range(2)], tmp_path / "raw")
    args = ["import-legacy", str(src), "--out", str(tmp_path / "s.zarr")]
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    resource.setrlimit(resource.RLIMIT_FSIZE, (40_000, hard))
    try:
        rc = main(args)
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
    err = capsys.readouterr().err
    assert rc == 2 and "disk full / file too large" in err and "Traceback" not in err, err
    assert main(args) == 0  # nothing half-written is in the way
    assert verify_store(tmp_path / "s.zarr")["episodes"] == 2


def _recording(tmp_path, rgb_name="000000/cam_rgb.png", version=1, depth_unit_m=1e-4) -> Path:
    folder = tmp_path / "frames"
    (folder / "000000").mkdir(parents=True, exist_ok=True)
    entry = {"rgb": rgb_name, "depth": "000000/cam_depth.png", "intrinsics": [1, 1, 1, 1], "T_base_ee": None}
    index = {"format": "pinchbot-frames", "version": version, "depth_unit_m": depth_unit_m}
    index["observations"] = [{"cameras": {"cam": entry}}]
    (folder / "frames.json").write_text(json.dumps(index))
    return folder


def test_recorded_frames_that_are_damaged_or_leave_their_folder_are_one_line_errors(tmp_path):
    from pinchbot.perception.recording import Recording

    folder = _recording(tmp_path)
    for content in (
        b"",
        b"not a png at all",
        b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR",
    ):  # empty, other, truncated
        (folder / "000000" / "cam_rgb.png").write_bytes(content)
        with pytest.raises(ValueError, match="cam_rgb.png: not a readable PNG image"):
            Recording(folder).frames(0)
    _recording(tmp_path, rgb_name="../../../../etc/passwd")
    with pytest.raises(ValueError, match="leaves the recording folder; refused"):
        Recording(folder).frames(0)
    _recording(tmp_path, version=7)
    with pytest.raises(ValueError, match="version 7 of the frames format"):
        Recording(folder)
    _recording(tmp_path, depth_unit_m=-1e-4)
    with pytest.raises(ValueError, match="depth_unit_m must be a positive number"):
        Recording(folder)


def test_perceive_writes_its_ply_with_the_usual_mode(tmp_path):
    from pinchbot.perception.cli import _write_cloud
    from pinchbot.utils.io import default_mode

    cloud = synthetic_episode(1, 64, seed=0).clouds[-1]
    _write_cloud(cloud, tmp_path / "c.ply")
    assert (tmp_path / "c.ply").stat().st_mode & 0o777 == default_mode(is_dir=False)
