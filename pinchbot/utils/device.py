"""``resolve_device(name)``: a torch device string checked against this machine, with clear errors.

Accepted: ``cpu``, ``cuda``, ``cuda:N``, ``mps`` and ``auto`` (CUDA if available, else MPS, else
CPU). A device this machine does not have, or a name torch does not know (``tpu``), is a
ValueError with one sentence saying which devices there are.
"""

from __future__ import annotations

import re

_KNOWN = "cpu, cuda, cuda:N, mps or auto"


def available_devices() -> list[str]:
    """The devices torch can use here, e.g. ``["cpu", "cuda:0"]``."""
    import torch

    out = (
        ["cpu"] + [f"cuda:{i}" for i in range(torch.cuda.device_count())]
        if torch.cuda.is_available()
        else ["cpu"]
    )
    if getattr(torch.backends, "mps", None) is not None and torch.backends.mps.is_available():
        out.append("mps")
    return out


def resolve_device(name: str | None, flag: str = "--device") -> str:
    """-> a device string torch accepts and this machine has (``"auto"`` picks the best one)."""
    import torch

    text = "cpu" if name is None else str(name).strip().lower()
    if text == "auto":
        if torch.cuda.is_available():
            return "cuda"
        return "mps" if "mps" in available_devices() else "cpu"
    m = re.fullmatch(r"(cpu|cuda|mps)(?::(\d+))?", text)
    if m is None:
        raise ValueError(
            f"{flag} {name!r}: unknown device (use {_KNOWN}; here: {', '.join(available_devices())})"
        )
    kind, index = m.group(1), m.group(2)
    have = available_devices()
    if kind == "cuda":
        if not torch.cuda.is_available():
            build = f"torch {torch.__version__}" + (
                " (a CPU-only build)" if torch.version.cuda is None else ""
            )
            raise ValueError(
                f"{flag} {name}: CUDA is not available on this machine ({build}); use --device cpu"
            )
        if index is not None and int(index) >= torch.cuda.device_count():
            raise ValueError(f"{flag} {name}: this machine has {torch.cuda.device_count()} CUDA device(s)")
    elif kind == "mps" and "mps" not in have:
        raise ValueError(f"{flag} {name}: Apple MPS is not available on this machine; use --device cpu")
    elif kind == "cpu" and index not in (None, "0"):
        raise ValueError(f"{flag} {name}: there is one CPU device, 'cpu'")
    return text
