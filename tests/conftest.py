"""Test-session settings.

The suite runs on two pytest-xdist workers (pyproject's addopts: ``-n 2 --dist loadfile``, one test file
per worker at a time, so module fixtures are built once). Each worker, and every process a test starts,
computes on one CPU thread: two workers with PyTorch's default of one thread per core would
oversubscribe a 2-core machine, which slows training steps many times over.
"""

import os

if os.environ.get("PYTEST_XDIST_WORKER"):
    for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[_var] = "1"
    import torch

    torch.set_num_threads(1)
