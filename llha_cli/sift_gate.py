"""A pixel budget for SIFT running on several threads at once.

OpenCV's SIFT holds a float pyramid of the image doubled in size, about 250 bytes per
input pixel: two 1.5-megapixel images at once peaked at 893 MB against 466 MB for the
same work one after the other (``benchmarks/bench_process.py --memory``). Threads admit
images until their pixels would pass the budget; the rest wait their turn. One image is
always admitted, however large, so nothing waits forever.
"""

from __future__ import annotations

import threading
from contextlib import contextmanager

SIFT_PIXEL_BUDGET = 2_100_000  # two images of up to ~1 MP (e.g. 1280 x 800) run side by side


class PixelGate:
    """Admit work of ``pixels`` while the admitted total stays within ``budget``."""

    def __init__(self, budget: int = SIFT_PIXEL_BUDGET):
        self.budget = budget
        self.in_use = 0
        self.cond = threading.Condition()

    @contextmanager
    def admit(self, pixels: int):
        with self.cond:
            self.cond.wait_for(lambda: self.in_use == 0 or self.in_use + pixels <= self.budget)
            self.in_use += pixels
        try:
            yield
        finally:
            with self.cond:
                self.in_use -= pixels
                self.cond.notify_all()


SIFT_GATE = PixelGate()  # one per process: every SIFT of llha passes it
