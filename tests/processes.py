"""Process helpers for tests (not a test module): SIGKILL a parent and see which of its children live on."""

from __future__ import annotations

import signal
import subprocess
import time


def sigkill_and_survivors(proc: subprocess.Popen, children: list, wait_s: float) -> list[int]:
    """SIGKILL ``proc`` and wait up to ``wait_s`` seconds for ``children`` (``psutil.Process`` objects
    taken while it ran) to exit; -> the PIDs of those still alive (zombies count as gone)."""
    import psutil

    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)

    def alive(p) -> bool:
        try:
            return p.status() != psutil.STATUS_ZOMBIE
        except psutil.NoSuchProcess:
            return False

    deadline = time.time() + wait_s
    while time.time() < deadline and any(alive(p) for p in children):
        time.sleep(0.1)
    return [p.pid for p in children if alive(p)]
