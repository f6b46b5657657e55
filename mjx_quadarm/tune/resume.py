"""The optimizer's state on disk after every step, so that a stopped tuning goes on where it stopped.

``Checkpoint(path, key)``: ``save(state)`` writes the state of ``descent.optimize`` (the next step,
the reals, the optimizer's moments, the best reals and loss, the windows' anchors, the history, the
skip flag) to ``path`` atomically (a temporary file renamed over it, so a kill leaves the previous
step's file or this one, never half of one); ``load()`` gives it back (NumPy leaves of the saved
dtypes) where its ``key`` (the tuning hash and the weighting) is this call's, else None, so a
resumed run computes what an uninterrupted one does, bit for bit on one machine. The file is the tuner's own (pickle): it is read only by the run that wrote
its folder.
"""

from __future__ import annotations

import os
import pickle
from pathlib import Path

import jax
import numpy as np


class Checkpoint:
    """One weighting's optimizer state at ``path``, valid for ``key`` only (module docstring)."""

    def __init__(self, path: str | Path, key: str):
        self.path, self.key = Path(path), str(key)

    def save(self, state: dict) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(self.path.name + ".tmp")
        arrays = {k: v for k, v in state.items() if k != "history"}  # the history: plain records, in their order
        payload = {"key": self.key, "state": {**jax.tree_util.tree_map(np.asarray, jax.device_get(arrays)),
                                              "history": [dict(rec) for rec in state.get("history", [])]}}
        with open(tmp, "wb") as fh:
            pickle.dump(payload, fh, protocol=pickle.HIGHEST_PROTOCOL)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, self.path)

    def load(self) -> dict | None:
        try:
            with open(self.path, "rb") as fh:
                payload = pickle.load(fh)
        except (OSError, EOFError, pickle.UnpicklingError, AttributeError, ImportError):
            return None
        if not isinstance(payload, dict) or payload.get("key") != self.key:
            return None
        return payload["state"]  # NumPy leaves, as saved

    def clear(self) -> None:
        for p in (self.path, self.path.with_name(self.path.name + ".tmp")):
            p.unlink(missing_ok=True)
