"""Run directories: atomic saves, the metrics log (CSV + TensorBoard), checkpoint history.

Shared by the trainer, the distillation and behaviour cloning, so every run directory is written
the same way: a file is written next to its destination and renamed over it (a killed process
leaves the previous version, never half of one), and metrics go to `progress.csv` (one row per
step, the first column the step) and, if asked, TensorBoard event files.
"""

from __future__ import annotations

import csv
import os
import shutil
from pathlib import Path
from typing import Any

CHECKPOINT = "checkpoint.pt"


def atomic_save(obj: Any, path: str | Path) -> Path:
    """`torch.save(obj)` to `path` through a temporary file and a rename."""
    import torch

    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)
    return path


def atomic_write(path: str | Path, write) -> Path:
    """Call `write(file)` on a binary temporary file, then rename it to `path`."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("wb") as f:
        write(f)
    os.replace(tmp, path)
    return path


def save_checkpoint(obj: Any, run_dir: str | Path, step: int | None = None, keep_every: int = 0) -> Path:
    """Write `run_dir/checkpoint.pt` atomically; with `keep_every` > 0 and `step` a multiple of it,
    also keep a copy as `checkpoint_{step}.pt` (the run's history). Returns checkpoint.pt's path."""
    path = atomic_save(obj, Path(run_dir) / CHECKPOINT)
    if keep_every > 0 and step is not None and step % keep_every == 0:
        kept = path.with_name(f"checkpoint_{step}.pt")
        tmp = kept.with_name(kept.name + ".tmp")
        shutil.copyfile(path, tmp)
        os.replace(tmp, kept)
    return path


class RunLogger:
    """Metrics of a run: a CSV (a header, then one row per `log`) and TensorBoard events.

    Args:
        run_dir: the run directory.
        step_key: the first column's name ("iteration", "round", "epoch").
        tensorboard: also write TensorBoard event files.
        keep_until: on resume, the checkpoint's step; rows after it (logged by a killed run past its
            last checkpoint) are dropped, since they are about to be run again.
        filename: the CSV file's name in `run_dir`.
    """

    def __init__(
        self,
        run_dir: str | Path,
        step_key: str = "iteration",
        tensorboard: bool = True,
        keep_until: int = 0,
        filename: str = "progress.csv",
    ) -> None:
        self.run_dir = Path(run_dir)
        self.step_key = step_key
        self.path = self.run_dir / filename
        self.writer = None
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            self.writer = SummaryWriter(str(self.run_dir), purge_step=keep_until + 1 if keep_until else None)
        self._fields: list[str] | None = None
        if self.path.exists():
            with self.path.open() as f:
                rows = list(csv.reader(f))
            if rows:
                self._fields = rows[0]
                kept = [r for r in rows[1:] if r and int(float(r[0])) <= keep_until]
                with self.path.open("w", newline="") as f:
                    csv.writer(f).writerows([rows[0], *kept])

    def log(self, step: int, metrics: dict[str, float]) -> None:
        """One row: `step` then the metrics (columns fixed by the first row; new keys are dropped)."""
        if self.writer is not None:
            for k, v in metrics.items():
                self.writer.add_scalar(k, v, step)
        row = {self.step_key: step} | metrics
        if self._fields is None:
            self._fields = list(row)
            with self.path.open("w", newline="") as f:
                csv.DictWriter(f, self._fields).writeheader()
        with self.path.open("a", newline="") as f:
            csv.DictWriter(f, self._fields, extrasaction="ignore").writerow(row)

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
