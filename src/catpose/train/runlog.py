"""Run logs: a JSONL of scalars always, TensorBoard when it is installed."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

__all__ = ["RunLog"]


class RunLog:
    """Appends one JSON object per record to ``folder/log.jsonl``.

    Args:
        folder: The stage folder.
        enabled: False on non-zero distributed ranks (nothing is written).
    """

    def __init__(self, folder: Path, enabled: bool = True):
        self.path = Path(folder) / "log.jsonl"
        self.enabled = enabled
        self._tb = None
        if enabled:
            try:
                from torch.utils.tensorboard import SummaryWriter

                self._tb = SummaryWriter(str(Path(folder) / "tensorboard"))
            except Exception:  # tensorboard is optional
                self._tb = None

    def write(self, kind: str, step: int, values: dict[str, Any]) -> None:
        """Record ``values`` (scalars) of ``kind`` (``train``/``val``) at ``step``."""
        if not self.enabled:
            return
        clean = {
            k: (None if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in values.items()
        }  # strict JSON has no inf/NaN: they are written as null
        record = {"kind": kind, "step": step, "time": round(time.time(), 3), **clean}
        with open(self.path, "a") as handle:
            handle.write(json.dumps(record) + "\n")
        if self._tb is not None:
            for key, value in values.items():
                if (
                    isinstance(value, (int, float))
                    and not isinstance(value, bool)
                    and math.isfinite(value)
                ):
                    self._tb.add_scalar(f"{kind}/{key}", value, step)

    def close(self) -> None:
        if self._tb is not None:
            self._tb.close()
