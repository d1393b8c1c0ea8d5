#!/usr/bin/env bash
# Sets up PinchBot from scratch: system library for Open3D, a virtual environment in .venv, the
# pinned torch in the build that fits the machine (CUDA where nvidia-smi lists an NVIDIA GPU, CPU
# elsewhere; scripts/torch_plan.py decides and says why), then the package. Safe to re-run.
#
#   bash scripts/setup.sh                 set up (or bring an existing .venv up to date)
#   bash scripts/setup.sh --print-plan    print which torch build would come from where, install nothing
#
# PINCHBOT_TORCH=auto|cpu|cuda (default auto) forces the torch build. The CPU build comes from the
# configured pip indexes / find-links when they offer torch==<pin>+cpu, else from PyTorch's CPU wheel
# index https://download.pytorch.org/whl/cpu. PYTHON names the interpreter for the venv (python3).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
case "${1:-}" in
  --print-plan) exec "$PY" scripts/torch_plan.py --venv .venv ;;
  "") ;;
  *) echo "setup.sh: error: unknown argument '$1' (use --print-plan or nothing)" >&2; exit 2 ;;
esac
PLAN=$("$PY" scripts/torch_plan.py --shell --venv .venv)
eval "$PLAN"
if ! ldconfig -p 2>/dev/null | grep -q libusb-1.0; then
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq && $SUDO apt-get install -y -qq libusb-1.0-0 >/dev/null
fi
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
# shellcheck disable=SC2086  # TORCH_PIP_ARGS is a word list (e.g. --extra-index-url URL)
.venv/bin/python -m pip install -q "$TORCH_REQUIREMENT" $TORCH_PIP_ARGS
.venv/bin/python -m pip install -q -e ".[dev]"
if [ "$TORCH_BUILD" = cpu ] && .venv/bin/python -m pip list 2>/dev/null | grep -qi '^nvidia-'; then
  echo "setup: note: .venv still holds nvidia-* wheels from an earlier CUDA install; the CPU torch" \
       "does not use them (remove them with .venv/bin/python -m pip uninstall to free the space)" >&2
fi
.venv/bin/python - "$TORCH_BUILD" <<'PYEOF'
import sys

import torch

planned = sys.argv[1]
build = f"CUDA {torch.version.cuda}" if torch.version.cuda else "CPU"
device = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "cpu (no CUDA device)"
print(f"setup: installed torch {torch.__version__} ({build} build), device: {device}")
if planned == "cuda" and not torch.cuda.is_available():
    print("setup: note: the CUDA build is installed but torch sees no CUDA device (driver?); "
          "PinchBot runs on the CPU until it does", file=sys.stderr)
PYEOF
