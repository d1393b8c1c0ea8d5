"""scripts/setup.sh's torch decision (scripts/torch_plan.py), with a fake nvidia-smi and fake indexes.

Nothing is installed or downloaded: the plan is printed by ``setup.sh --print-plan`` / ``torch_plan.py``
with PATH, HOME and the PIP_* variables pointed at temporary folders.
"""

from __future__ import annotations

import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PLAN = ROOT / "scripts" / "torch_plan.py"
PIN = re.search(r'"torch==([^"]+)"', (ROOT / "pyproject.toml").read_text()).group(1)
TAG = f"cp{sys.version_info.major}{sys.version_info.minor}"
CPU_WHEEL = f"torch-{PIN}+cpu-{TAG}-{TAG}-manylinux_2_28_x86_64.whl"
GPU_LINE = "GPU 0: NVIDIA H100 80GB HBM3 (UUID: GPU-00000000-1111-2222-3333-444444444444)"


def _fake_nvidia_smi(bin_dir: Path, gpu: bool) -> None:
    bin_dir.mkdir(parents=True, exist_ok=True)
    body = (
        f'echo "{GPU_LINE}"; exit 0'
        if gpu
        else 'echo "NVIDIA-SMI has failed because it couldn\'t communicate with the NVIDIA driver."; exit 9'
    )
    script = bin_dir / "nvidia-smi"
    script.write_text(f"#!/bin/sh\n{body}\n")
    script.chmod(0o755)


def _env(tmp_path: Path, gpu: bool, **pip) -> dict:
    """A hermetic environment: fake nvidia-smi first on PATH, a home without pip config, and only the
    given PIP_* variables (None: leave the variable out)."""
    _fake_nvidia_smi(tmp_path / "bin", gpu)
    home = tmp_path / "home"
    home.mkdir(exist_ok=True)
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PIP_", "PINCHBOT_"))}
    env.update(PATH=f"{tmp_path / 'bin'}{os.pathsep}{os.environ['PATH']}", HOME=str(home))
    env["XDG_CONFIG_HOME"] = str(home / ".config")
    for key, value in pip.items():
        if value is not None:
            env[key] = value
    return env


def _index(root: Path, wheel_names: list[str]) -> str:
    """A PEP 503 file:// simple index whose torch page lists ``wheel_names``."""
    page = root / "torch"
    page.mkdir(parents=True)
    links = "".join(f'<a href="../../files/{n}#sha256=00">{n}</a><br/>\n' for n in wheel_names)
    (page / "index.html").write_text(f"<!DOCTYPE html><html><body>\n{links}</body></html>\n")
    return root.as_uri()


def _wheel_folder(folder: Path, names: list[str]) -> str:
    folder.mkdir(parents=True)
    for n in names:
        (folder / n).write_bytes(b"")
    return str(folder)


def _print_plan(env: dict) -> str:
    proc = subprocess.run(
        ["bash", str(ROOT / "scripts" / "setup.sh"), "--print-plan"],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


def _shell_plan(env: dict) -> dict:
    proc = subprocess.run(
        [sys.executable, str(PLAN), "--shell"], env=env, capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 0, proc.stderr
    return dict(line.split("=", 1) for line in proc.stdout.splitlines())


def test_public_index_alone_without_gpu_plans_the_cpu_build_from_pytorchs_cpu_index(tmp_path):
    env = _env(tmp_path, gpu=False, PIP_CONFIG_FILE=os.devnull, PIP_INDEX_URL="https://pypi.org/simple")
    out = _print_plan(env)
    assert out.startswith(f"torch plan: CPU build, pip install torch=={PIN}+cpu --extra-index-url ")
    assert "https://download.pytorch.org/whl/cpu" in out.splitlines()[0]
    assert "nvidia-smi lists no NVIDIA GPU" in out


def test_nvidia_smi_listing_a_gpu_plans_the_cuda_build_even_beside_a_cpu_wheel_folder(tmp_path):
    folder = _wheel_folder(tmp_path / "wheels", [CPU_WHEEL])
    env = _env(tmp_path, gpu=True, PIP_CONFIG_FILE=os.devnull, PIP_FIND_LINKS=folder)
    out = _print_plan(env)
    # "===" so that pip cannot pick the local +cpu wheel of the folder for "==PIN".
    assert out.startswith(f"torch plan: CUDA build, pip install torch==={PIN}\n")
    assert GPU_LINE in out and "nvidia-smi lists 1 GPU(s)" in out
    expected = {"TORCH_BUILD": "cuda", "TORCH_REQUIREMENT": f"torch==={PIN}", "TORCH_PIP_ARGS": "''"}
    assert _shell_plan(env) == expected


def test_a_find_links_folder_with_the_cpu_wheel_is_used_without_pytorchs_index(tmp_path):
    folder = _wheel_folder(tmp_path / "wheels", [CPU_WHEEL, "numpy-2.0.0-cp311-cp311-linux_x86_64.whl"])
    env = _env(tmp_path, gpu=False, PIP_CONFIG_FILE=os.devnull, PIP_FIND_LINKS=folder)
    out = _print_plan(env)
    assert out.startswith(f"torch plan: CPU build, pip install torch=={PIN}+cpu\n")
    assert f"from: {folder} (configured" in out
    assert _shell_plan(env)["TORCH_PIP_ARGS"] == "''"


def test_a_folder_with_only_another_torch_version_does_not_count_as_offering_the_cpu_build(tmp_path):
    other = f"torch-9.9.9+cpu-{TAG}-{TAG}-manylinux_2_28_x86_64.whl"
    folder = _wheel_folder(tmp_path / "wheels", [other, f"torch-{PIN}-{TAG}-{TAG}-manylinux_2_28_x86_64.whl"])
    env = _env(tmp_path, gpu=False, PIP_CONFIG_FILE=os.devnull, PIP_FIND_LINKS=folder)
    plan = _shell_plan(env)
    assert plan["TORCH_BUILD"] == "cpu"
    assert plan["TORCH_PIP_ARGS"] == "'--extra-index-url https://download.pytorch.org/whl/cpu'"


def test_file_indexes_with_and_without_the_cpu_build_are_probed(tmp_path):
    with_cpu = _index(tmp_path / "idx_cpu", [CPU_WHEEL])
    without = _index(tmp_path / "idx_plain", [f"torch-{PIN}-{TAG}-{TAG}-manylinux_2_28_x86_64.whl"])
    env = _env(tmp_path, gpu=False, PIP_CONFIG_FILE=os.devnull, PIP_INDEX_URL=without)
    assert "--extra-index-url" in _shell_plan(env)["TORCH_PIP_ARGS"]
    env["PIP_EXTRA_INDEX_URL"] = with_cpu
    out = _print_plan(env)
    assert out.startswith(f"torch plan: CPU build, pip install torch=={PIN}+cpu\n")
    assert f"probed index {without}: does not offer it" in out
    assert f"probed index {with_cpu}: offers it" in out


def test_pip_config_file_find_links_is_read_and_environment_variables_override_it(tmp_path):
    folder = _wheel_folder(tmp_path / "wheels", [CPU_WHEEL])
    conf = tmp_path / "pip.conf"
    conf.write_text(f"[global]\nfind-links = {folder}\nindex-url = https://pypi.org/simple\n")
    env = _env(tmp_path, gpu=False, PIP_CONFIG_FILE=str(conf))
    assert _shell_plan(env)["TORCH_PIP_ARGS"] == "''"
    env["PIP_FIND_LINKS"] = str(tmp_path / "empty")
    assert "download.pytorch.org/whl/cpu" in _shell_plan(env)["TORCH_PIP_ARGS"]


@pytest.mark.parametrize("value, build", [("cpu", "cpu"), ("cuda", "cuda"), ("auto", "cuda"), ("CPU", "cpu")])
def test_pinchbot_torch_overrides_the_detection(tmp_path, value, build):
    env = _env(tmp_path, gpu=True, PIP_CONFIG_FILE=os.devnull, PINCHBOT_TORCH=value)
    plan = _shell_plan(env)
    assert plan["TORCH_BUILD"] == build
    if value != "auto":
        assert f"forced by PINCHBOT_TORCH={value.lower()}" in _print_plan(env)


def test_a_bad_override_is_refused_by_name(tmp_path):
    env = _env(tmp_path, gpu=False, PIP_CONFIG_FILE=os.devnull, PINCHBOT_TORCH="gpu")
    proc = subprocess.run(
        ["bash", str(ROOT / "scripts" / "setup.sh"), "--print-plan"], env=env, capture_output=True, text=True
    )
    assert proc.returncode == 2
    assert "PINCHBOT_TORCH must be one of auto, cpu, cuda, got 'gpu'" in proc.stderr
    assert proc.stdout == ""


def test_macos_and_arm_take_the_plain_wheel_which_is_the_cpu_build_there(tmp_path):
    spec = importlib.util.spec_from_file_location("torch_plan", PLAN)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    env = _env(tmp_path, gpu=False, PIP_CONFIG_FILE=os.devnull)
    for system, machine in (("Darwin", "arm64"), ("Linux", "aarch64")):
        plan = mod.plan(env, machine=machine, system=system)
        assert (plan["build"], plan["requirement"], plan["pip_args"]) == ("cpu", f"torch=={PIN}", [])
    assert mod.plan(env, machine="x86_64", system="Linux")["requirement"] == f"torch=={PIN}+cpu"
