#!/usr/bin/env python3
"""Which build of the pinned torch ``scripts/setup.sh`` installs, from where, and why.

Run with the system ``python3`` before the virtual environment exists: standard library only.

The decision:
- ``PINCHBOT_TORCH`` (``auto`` by default, ``cpu`` or ``cuda``) forces a build; ``auto`` takes the CUDA
  build where ``nvidia-smi -L`` (found on ``PATH``) lists a GPU, the CPU build elsewhere.
- CUDA build: ``torch===<pin>``, the package index's own build (on Linux x86_64 and Windows the
  PyPI wheel of torch is the CUDA build); ``===`` keeps pip from taking a local ``+cpu`` build that
  a configured wheel folder or index may also offer (``==2.13.0`` would match ``2.13.0+cpu``).
- CPU build: ``torch==<pin>+cpu`` from the configured indexes / find-links when one of them offers
  that wheel, otherwise the same requirement with PyTorch's CPU wheel index added
  (``--extra-index-url https://download.pytorch.org/whl/cpu``; the other dependencies still come from
  the configured indexes). On macOS and Linux aarch64 the plain wheel of the package index is already
  the CPU build, so ``torch==<pin>`` from the configured indexes.

The configured indexes are read the way pip reads them: config files (global, user unless
``PIP_CONFIG_FILE`` names an existing file, site = the target environment, ``PIP_CONFIG_FILE``;
none at all when ``PIP_CONFIG_FILE`` is ``/dev/null``), then ``PIP_INDEX_URL``,
``PIP_EXTRA_INDEX_URL``, ``PIP_FIND_LINKS``. A local folder or ``file://`` index is probed for a
``torch-<pin>+cpu-<python tag>-...whl``; ``https://pypi.org/simple`` is known to hold no local
(``+cpu``) versions; any other remote index is asked for its ``torch/`` page (5 s timeout).

Usage: ``python3 scripts/torch_plan.py [--shell] [--venv .venv]``; prints the plan (``--shell``: as
``NAME=value`` lines for ``eval`` in setup.sh, the plan itself on stderr). Exit status 2 with a
one-line error on a bad ``PINCHBOT_TORCH``.
"""

from __future__ import annotations

import argparse
import configparser
import os
import platform
import re
import shlex
import subprocess
import sys
import urllib.request
from pathlib import Path

PYTORCH_CPU_INDEX = "https://download.pytorch.org/whl/cpu"
PYPI_SIMPLE = "https://pypi.org/simple"
OVERRIDE_VAR = "PINCHBOT_TORCH"
CHOICES = ("auto", "cpu", "cuda")
ROOT = Path(__file__).resolve().parent.parent


def torch_pin(pyproject: Path = ROOT / "pyproject.toml") -> str:
    """The pinned torch version of the package's dependencies (``"torch==X"`` in pyproject.toml)."""
    match = re.search(r'"torch==([0-9][^"+;]*)"', pyproject.read_text())
    if not match:
        raise ValueError(f'{pyproject}: no pinned "torch==X" dependency')
    return match.group(1)


def detect_gpus(env: dict) -> list[str]:
    """GPU lines of ``nvidia-smi -L`` on ``env['PATH']`` (empty when it is missing or fails)."""
    try:
        proc = subprocess.run(
            ["nvidia-smi", "-L"], capture_output=True, text=True, timeout=20, env=env, check=False
        )
    except (OSError, subprocess.TimeoutExpired):
        return []
    if proc.returncode != 0:
        return []
    return [line.strip() for line in proc.stdout.splitlines() if line.strip().startswith("GPU ")]


def _config_files(env: dict, venv: Path | None) -> list[Path]:
    """pip's configuration files in load order (later ones win)."""
    env_file = env.get("PIP_CONFIG_FILE")
    if env_file == os.devnull:
        return []
    xdg_dirs = env.get("XDG_CONFIG_DIRS", "/etc/xdg").split(":")
    files = [Path(d) / "pip" / "pip.conf" for d in xdg_dirs if d] + [Path("/etc/pip.conf")]
    if not (env_file and Path(env_file).exists()):
        home = Path(env.get("HOME", str(Path.home())))
        xdg_home = Path(env.get("XDG_CONFIG_HOME", str(home / ".config")))
        files += [home / ".pip" / "pip.conf", xdg_home / "pip" / "pip.conf"]
    if venv is not None:
        files.append(venv / "pip.conf")
    if env_file:
        files.append(Path(env_file))
    return [f for f in files if f.is_file()]


def pip_sources(env: dict, venv: Path | None = None) -> dict:
    """``{"index_url": str, "extra_index_urls": [...], "find_links": [...]}`` as pip would see them."""
    values: dict[str, str] = {}
    for path in _config_files(env, venv):
        parser = configparser.RawConfigParser()
        try:
            parser.read(path)
        except configparser.Error:
            continue
        for section in ("global", "install"):
            if parser.has_section(section):
                for key in ("index-url", "extra-index-url", "find-links", "no-index"):
                    if parser.has_option(section, key):
                        values[key] = parser.get(section, key)
    for key in ("index-url", "extra-index-url", "find-links", "no-index"):
        var = "PIP_" + key.upper().replace("-", "_")
        if var in env:
            values[key] = env[var]
    index = values.get("index-url", "").split()
    no_index = values.get("no-index", "").strip().lower() in ("1", "true", "yes", "on")
    return {
        "index_url": None if no_index else (index[0] if index else PYPI_SIMPLE),
        "extra_index_urls": [] if no_index else values.get("extra-index-url", "").split(),
        "find_links": values.get("find-links", "").split(),
    }


def _cpu_wheel_re(version: str, python_tag: str) -> re.Pattern:
    return re.compile(rf"torch-{re.escape(version)}\+cpu-{python_tag}-[^\s\"'<>/]*\.whl")


def _local_path(location: str) -> Path | None:
    if location.startswith("file://"):
        return Path(urllib.request.url2pathname(location[len("file://") :]))
    if "://" not in location:
        return Path(location)
    return None


def probe(location: str, kind: str, version: str, python_tag: str) -> tuple[bool | None, str]:
    """Does ``location`` (a find-links folder/page or a simple index) offer the CPU wheel?

    Returns (True / False / None for unknown, a few words on how that was found).
    """
    pattern = _cpu_wheel_re(version, python_tag)
    local = _local_path(location)
    if local is not None:
        if kind == "index":
            local = local / "torch"
        if local.is_dir():
            names = [p.name for p in local.iterdir()]
            page = local / "index.html"
            if page.is_file():
                names.append(page.read_text(errors="replace"))
            hit = any(pattern.search(n) for n in names)
            return hit, "local folder"
        if local.is_file():
            return bool(pattern.search(local.read_text(errors="replace"))), "local page"
        return False, "no such folder"
    if location.rstrip("/") in (PYPI_SIMPLE, "https://pypi.python.org/simple"):
        return False, "PyPI holds no local (+cpu) versions"
    if location.rstrip("/") == PYTORCH_CPU_INDEX:
        return True, "PyTorch's CPU wheel index"
    url = location.rstrip("/") + ("/torch/" if kind == "index" else "")
    try:
        with urllib.request.urlopen(url, timeout=5) as resp:  # noqa: S310 (pip's own configured index)
            return bool(pattern.search(resp.read().decode(errors="replace"))), "asked the index"
    except OSError as err:
        return None, f"unreachable ({type(err).__name__})"


def plan(env: dict, venv: Path | None = None, machine: str | None = None, system: str | None = None) -> dict:
    """The install decision: build, requirement, extra pip arguments, sources probed and why."""
    choice = env.get(OVERRIDE_VAR, "auto").strip().lower() or "auto"
    if choice not in CHOICES:
        raise ValueError(f"{OVERRIDE_VAR} must be one of {', '.join(CHOICES)}, got {env[OVERRIDE_VAR]!r}")
    version = torch_pin()
    python_tag = f"cp{sys.version_info.major}{sys.version_info.minor}"
    machine = (machine or platform.machine()).lower()
    system = (system or platform.system()).lower()
    gpus = detect_gpus(env)
    if choice == "auto":
        build = "cuda" if gpus else "cpu"
        why = f"nvidia-smi lists {len(gpus)} GPU(s)" if gpus else "nvidia-smi lists no NVIDIA GPU"
    else:
        build = choice
        why = f"forced by {OVERRIDE_VAR}={choice}"
    sources = pip_sources(env, venv)
    probed = []
    if build == "cuda":
        requirement, pip_args = f"torch==={version}", []
        where = "the configured package index (its torch wheel is the CUDA build on Linux x86_64)"
    elif system == "darwin" or machine in ("aarch64", "arm64"):
        requirement, pip_args = f"torch=={version}", []
        where = f"the configured package index (its torch wheel is the CPU build on {system} {machine})"
    else:
        locations = [(f, "find-links") for f in sources["find_links"]]
        locations += [(u, "index") for u in [sources["index_url"], *sources["extra_index_urls"]] if u]
        offered = None
        for location, kind in locations:
            found, how = probe(location, kind, version, python_tag)
            probed.append({"location": location, "kind": kind, "cpu_wheel": found, "how": how})
            if found and offered is None:
                offered = location
        requirement = f"torch=={version}+cpu"
        if offered:
            pip_args, where = [], f"{offered} (configured; offers torch-{version}+cpu for {python_tag})"
        else:
            pip_args = ["--extra-index-url", PYTORCH_CPU_INDEX]
            where = f"{PYTORCH_CPU_INDEX} (no configured index offers torch-{version}+cpu for {python_tag})"
    return {
        "build": build,
        "requirement": requirement,
        "pip_args": pip_args,
        "where": where,
        "why": why,
        "gpus": gpus,
        "override": f"{OVERRIDE_VAR}={choice}",
        "sources": sources,
        "probed": probed,
    }


def describe(p: dict) -> str:
    lines = [
        f"torch plan: {p['build'].upper()} build, pip install {' '.join([p['requirement'], *p['pip_args']])}",
        f"  why: {p['why']} ({p['override']}; {OVERRIDE_VAR}=cpu|cuda|auto chooses)",
        f"  from: {p['where']}",
    ]
    for gpu in p["gpus"]:
        lines.append(f"  gpu: {gpu}")
    for item in p["probed"]:
        found = {True: "offers it", False: "does not offer it", None: "unknown"}[item["cpu_wheel"]]
        lines.append(f"  probed {item['kind']} {item['location']}: {found} ({item['how']})")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--shell", action="store_true", help="print NAME=value lines for setup.sh")
    parser.add_argument("--venv", default=None, help="the target virtual environment (its pip.conf)")
    args = parser.parse_args(argv)
    try:
        p = plan(dict(os.environ), Path(args.venv) if args.venv else None)
    except ValueError as err:
        print(f"torch_plan: error: {err}", file=sys.stderr)
        return 2
    if args.shell:
        print(describe(p), file=sys.stderr)
        print(f"TORCH_BUILD={shlex.quote(p['build'])}")
        print(f"TORCH_REQUIREMENT={shlex.quote(p['requirement'])}")
        print(f"TORCH_PIP_ARGS={shlex.quote(' '.join(p['pip_args']))}")
    else:
        print(describe(p))
    return 0


if __name__ == "__main__":
    sys.exit(main())
