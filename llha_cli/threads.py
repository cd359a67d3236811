"""One thread inside the numerical kernels, so every entry point gives the same bits.

OpenBLAS (numpy's products) and torch's CPU kernels split their work by thread count,
and the last bits of a product change with the split. LLHA-Net's instance norms and
cluster softmaxes amplify those bits (logits moved by up to 6e-4 between 1 and 2
OpenBLAS threads), so a score, a mask or a ``--robust none`` pose depended on
``OPENBLAS_NUM_THREADS``. Inside :func:`single_threaded_kernels` BLAS (and torch, when it
is loaded) run on one thread whatever the environment says; llha parallelises across
images and pairs instead, where the split cannot change a result.

The limit is process-wide (BLAS has one setting), so it is reference-counted: the first
caller sets it, the last one restores the user's setting, and concurrent callers (the
batch engine's threads) never see it lifted under them. threadpoolctl 3.8 lets only the
first Python thread that set an OpenBLAS limit change it again and silently ignores the
others; the first and the last caller here can be any of the engine's threads, so each
takes that role explicitly (:func:`_take_blas_control`) while it holds the lock.
"""

from __future__ import annotations

import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager

_lock = threading.Lock()
_depth = 0
_restore: list = []  # what the outermost caller restores: (threadpoolctl limiter | None, torch threads | None)
_controller = None


def _blas_controller():
    """threadpoolctl's view of the loaded BLAS libraries, found once (numpy loads its
    OpenBLAS at import, before any llha kernel runs)."""
    global _controller
    if _controller is None:
        from threadpoolctl import ThreadpoolController

        _controller = ThreadpoolController().select(user_api="blas")
    return _controller


def find_blas_libraries() -> None:
    """Find the loaded BLAS libraries now (about 15 ms, once per process) rather than in the
    first kernel: :class:`~llha_cli.pipeline.Matcher` calls it while SIFT runs."""
    _blas_controller()


def _take_blas_control() -> None:
    """Make the calling thread the one whose OpenBLAS limits count (threadpoolctl >= 3.8
    ignores the limits set by any other thread than the first; before 3.8 there is no such
    rule). Called under ``_lock``, so no other llha caller is changing the limit."""
    import threadpoolctl

    controller = getattr(threadpoolctl, "OpenBLASController", None)
    if controller is not None and hasattr(controller, "clear_controlling_thread"):
        controller.clear_controlling_thread(force=True)


@contextmanager
def single_threaded_kernels() -> Iterator[None]:
    """Run the body with BLAS, and torch's intra-op pool when torch is imported, on one
    thread; the previous settings come back when the last concurrent caller leaves."""
    global _depth
    with _lock:
        if _depth == 0:
            _take_blas_control()
            limiter = _blas_controller().limit(limits=1)
            torch = sys.modules.get("torch")
            torch_threads = None
            if torch is not None and torch.get_num_threads() != 1:
                torch_threads = torch.get_num_threads()
                torch.set_num_threads(1)
            _restore[:] = [limiter, torch_threads]
        _depth += 1
    try:
        yield
    finally:
        with _lock:
            _depth -= 1
            if _depth == 0:
                limiter, torch_threads = _restore
                _take_blas_control()
                limiter.restore_original_limits()
                if torch_threads is not None:
                    sys.modules["torch"].set_num_threads(torch_threads)
                _restore.clear()


def single_threaded(fn):
    """Decorator: ``fn`` runs inside :func:`single_threaded_kernels`."""
    import functools

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with single_threaded_kernels():
            return fn(*args, **kwargs)

    return wrapper
