"""How the C allocator treats the large buffers a training step frees: keep them, or give them back.

glibc's malloc serves every request above its mmap threshold (128 KiB at first, moving with what is
freed) with a fresh ``mmap`` and returns it to the kernel on ``free``. A CPU training step allocates
and frees its activations and gradients (tens of MiB at batch 64) every step, so each step faults
them in again page by page, zero-filled: measured on the demo's recipe, ~32,000 minor page faults a
step and 25-40 % of the wall time in the kernel (docs/training.md). ``keep`` raises the threshold to
glibc's cap (32 MiB on 64-bit) and the trim threshold to 1 GiB, so freed buffers stay in the heap and
the next step reuses them.

The settings are the process's from then on (they cannot be undone for memory already handed out);
a training run sets them in its own process (the demo and ``experiment --jobs`` train in workers).
The arithmetic is untouched: the same numbers either way. Elsewhere than glibc (macOS, musl) there is
nothing to set and ``keep`` does nothing.
"""

from __future__ import annotations

import ctypes

MALLOC_MODES = ("keep", "system")
_M_TRIM_THRESHOLD = -1  # glibc's mallopt parameter numbers (malloc.h)
_M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD_BYTES = 32 * 1024 * 1024  # glibc's largest (DEFAULT_MMAP_THRESHOLD_MAX, 64-bit)
TRIM_THRESHOLD_BYTES = 1 << 30


def set_malloc(mode: str) -> str:
    """Apply ``mode`` ("keep" or "system") to this process's allocator; -> what is in effect: "keep"
    when glibc took the settings, "system" otherwise (asked for, or not glibc)."""
    if mode not in MALLOC_MODES:
        raise ValueError(f"malloc mode must be one of {MALLOC_MODES}, got {mode!r}")
    if mode == "system":
        return "system"
    try:
        mallopt = ctypes.CDLL(None).mallopt  # the C library the interpreter runs on
    except (OSError, AttributeError):
        return "system"
    took = mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES) == 1
    took = took and mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES) == 1
    return "keep" if took else "system"
