"""TensorBoard event files in a run folder (``RUN_DIR/tb``), the same for every trainer.

Policy training, encoder pre-training and steering each write their curves here, so one
``tensorboard --logdir RUNS`` shows them side by side. A resumed run drops the events a killed run
wrote after its last checkpoint (TensorBoard's ``purge_step``), so no curve has a step twice.
"""

from __future__ import annotations

from pathlib import Path

TENSORBOARD = "tb"


def tensorboard_writer(run_dir: str | Path, resumed_step: int = 0):
    """A ``SummaryWriter`` logging into ``run_dir/tb``, or None without tensorboard installed (the
    run's CSV log is enough to train). ``resumed_step``: the checkpoint's step a resumed run starts
    from; events after it, from the run that was interrupted, are dropped."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # tensorboard is a dependency, but a missing one must not stop training
        return None
    purge = resumed_step + 1 if resumed_step > 0 else None
    return SummaryWriter(str(Path(run_dir) / TENSORBOARD), purge_step=purge)
