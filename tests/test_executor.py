"""The job fan-out (pinchbot.utils.executor): local processes and Ray give the same results in order."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import numpy as np
import pytest

from pinchbot.utils.executor import LocalExecutor, RayExecutor, make_executor

TAG = "PINCHBOT_EXECUTOR_TEST_TAG"  # set by the initializer in a worker (process state that Ray shares too)


def _slow_square(x: int) -> int:
    time.sleep(0.05 * (3 - x % 4))  # later items tend to finish first
    return x * x


def _init(tag: str) -> None:
    os.environ[TAG] = tag


def _tagged(x: int) -> tuple:
    return os.environ.get(TAG), x, os.getpid()


def _fail_on_three(x: int) -> int:
    if x == 3:
        raise ValueError("job 3 failed")
    return x


@pytest.mark.parametrize("workers", [1, 3])
def test_local_executor_yields_results_in_item_order_for_any_worker_count(workers):
    ex = LocalExecutor(workers)
    assert list(ex.map(_slow_square, range(8))) == [x * x for x in range(8)]
    pairs = list(ex.map_unordered(_slow_square, range(8)))
    assert sorted(pairs) == [(x, x * x) for x in range(8)]


def test_local_initializer_runs_in_every_worker_before_its_jobs():
    out = list(LocalExecutor(2).map(_tagged, range(6), initializer=_init, initargs=("ready",)))
    assert [o[:2] for o in out] == [("ready", x) for x in range(6)]
    assert os.getpid() not in {o[2] for o in out} and len({o[2] for o in out}) <= 2


@pytest.mark.parametrize("workers", [1, 2])
def test_a_failed_job_raises_in_the_caller(workers):
    with pytest.raises(ValueError, match="job 3 failed"):
        list(LocalExecutor(workers).map(_fail_on_three, range(6)))


def test_bad_executor_settings_are_one_line_errors():
    with pytest.raises(ValueError, match="executor must be one of"):
        make_executor("slurm")
    with pytest.raises(ValueError, match="only for the Ray executor"):
        make_executor("local", address="auto")
    with pytest.raises(ValueError, match="workers"):
        LocalExecutor(0)


def test_a_fresh_single_worker_runs_in_a_new_process_and_a_plain_one_in_this_one():
    fresh = list(LocalExecutor(1, fresh=True).map(_tagged, [7], initializer=_init, initargs=("fresh",)))
    assert fresh[0][:2] == ("fresh", 7) and fresh[0][2] != os.getpid()
    os.environ.pop(TAG, None)
    plain = list(LocalExecutor(1).map(_tagged, [7]))
    assert plain == [(None, 7, os.getpid())]


def test_ray_executor_without_ray_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # as if ray were not installed
    with pytest.raises(ImportError, match=r"pinchbot\[ray\]"):
        RayExecutor()


def _same_episodes(a, b) -> bool:
    return len(a) == len(b) and all(
        x.seed == y.seed and np.array_equal(x.actions, y.actions) and np.array_equal(x.clouds, y.clouds)
        for x, y in zip(a, b)
    )


def test_collect_over_two_processes_writes_the_same_store_as_in_process(tmp_path):
    from pinchbot.data.store import read_episodes
    from pinchbot.sim.collect import collect_demonstrations

    kw = dict(n=2, seed=3, diameters_m=[0.08, 0.11], heights_m=[0.05, 0.07], progress=False)
    one = collect_demonstrations(tmp_path / "one.zarr", **kw)
    two = collect_demonstrations(tmp_path / "two.zarr", executor=LocalExecutor(2), **kw)
    assert _same_episodes(read_episodes(one), read_episodes(two))


def test_collect_command_refuses_an_address_without_ray(tmp_path):
    cmd = [
        sys.executable,
        "-m",
        "pinchbot.cli",
        "collect",
        "--episodes",
        "1",
        "--out",
        str(tmp_path / "x.zarr"),
    ]
    bad = subprocess.run(cmd + ["--address", "auto"], capture_output=True, text=True)
    assert bad.returncode == 2 and "--address is only for the Ray executor" in bad.stderr


def ray_executor_matches_local(tmp: str) -> None:
    """The Ray half of the test below, run in its own process (``python tests/test_executor.py DIR``):
    a local one-CPU Ray instance (starts in ~15 s on a shared 2-core machine). In its own process
    because Ray inside a pytest-xdist worker has taken the worker down with it ("node down")."""
    from pathlib import Path

    import ray

    from pinchbot.data.store import read_episodes
    from pinchbot.sim.collect import collect_demonstrations

    ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False)
    # This module is not importable in Ray's workers: ship its functions by value.
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    try:
        ex = RayExecutor()
        assert list(ex.map(_slow_square, range(5))) == [x * x for x in range(5)]
        tagged = list(ex.map(_tagged, range(4), initializer=_init, initargs=("ray",)))
        assert [t[:2] for t in tagged] == [("ray", x) for x in range(4)]
        assert sorted(ex.map_unordered(_slow_square, range(4))) == [(x, x * x) for x in range(4)]
        with pytest.raises(ValueError, match="job 3 failed"):
            list(ex.map(_fail_on_three, range(5)))
        kw = dict(n=1, seed=5, diameters_m=[0.09], heights_m=[0.06], progress=False)
        local = collect_demonstrations(Path(tmp) / "local.zarr", **kw)
        remote = collect_demonstrations(Path(tmp) / "ray.zarr", executor=ex, **kw)
        assert _same_episodes(read_episodes(local), read_episodes(remote))
    finally:
        ray.shutdown()


def test_ray_executor_matches_local_in_order_with_and_without_initializer(tmp_path):
    pytest.importorskip("ray")
    proc = subprocess.run(
        [sys.executable, __file__, str(tmp_path)], capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "ray executor matches local" in proc.stdout


if __name__ == "__main__":
    ray_executor_matches_local(sys.argv[1])
    print("ray executor matches local")
