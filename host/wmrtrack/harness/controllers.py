"""The interface every controller the closed loop drives shares: the golden model (f64,
f32), the C core (SIL, and its frame-emitting variant), a board over its link (PIL on
QEMU or hardware, a live board), and the lockstep pairs and trios that step several
together. closed_loop.run needs only these two methods."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class StepController(Protocol):
    """N robots' controllers, stepped once a period."""

    def start(self) -> np.ndarray:
        """IDLE -> RUN for every robot that can; which did (the next step initialises)."""
        ...

    def step(self, k: int, frame: dict[str, np.ndarray], kind: str = "measured") -> dict[str, np.ndarray]:
        """Period k from a measured ("measured") or raw sensor ("raw") frame: every output
        field (golden.controller.ALL_FIELDS) as an array over the robots."""
        ...
