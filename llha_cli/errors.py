"""One base for every error llha reports to a user, and the one-line formatter.

Each :class:`LlhaError` names the file, image pair or option it is about; the CLI prints
it as one ``error:`` line and ``llha batch`` records it as a failed pair. Anything else
(a ``TypeError``, an ``IndexError`` in llha's own code) is a bug and stays a traceback.
The concrete classes also subclass ``ValueError`` so that code written against
llha 0.3 (``except ValueError``) keeps working.
"""

from __future__ import annotations


class LlhaError(Exception):
    """A bad input, option, file or pair; the message is one line for the user."""


class ConfigError(LlhaError, ValueError):
    """An option or setting out of range (raised when a config is constructed)."""


class PipelineError(LlhaError, ValueError):
    """A pair the pipeline cannot handle (no keypoints, too few matches, no pose); the
    message names the image(s)."""


def _is_opencv_error(e: BaseException) -> bool:
    return type(e).__name__ == "error" and type(e).__module__.startswith("cv2")


def first_line(e: BaseException, limit: int = 300) -> str:
    """A one-line reason for an exception: its first non-empty line, or for OpenCV's
    errors (``OpenCV(...) file:line: error: (-215:Assertion failed) reason in function``)
    the reason after ``error:`` on its last line; the type's name when the text is empty."""
    lines = [line.strip() for line in str(e).splitlines() if line.strip()]
    if not lines:
        return type(e).__name__
    if _is_opencv_error(e):
        return lines[-1].split("error:", 1)[-1].strip()[:limit]
    return lines[0][:limit]
