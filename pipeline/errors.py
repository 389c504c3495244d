"""The pipeline's exceptions.

``InputError`` and its subclasses are the user's mistakes (a bad spec, a bad video, bad arguments):
their message is one line that names the field or the file and what is wrong, and the CLI turns them
into exit status 2 without a traceback. Anything else is a bug or an environment failure (exit 1).
"""

from __future__ import annotations

from collections.abc import Callable


class VbiError(Exception):
    """Base class of every error the pipeline raises on purpose."""


class InputError(VbiError):
    """Bad input from the user; ``str(err)`` is one line naming what is wrong."""


class SpecError(InputError):
    """The job spec is invalid.

    ``errors`` lists ``(field_path, message)`` pairs, e.g. ``("bridge_points[2].pixel",
    "outside the 1920×1080 frame")``; ``str(err)`` joins them as ``"path: message; ..."``.
    """

    def __init__(self, errors: list[tuple[str, str]]):
        self.errors = list(errors)
        super().__init__("; ".join(f"{f}: {m}" if f else m for f, m in self.errors))


class VideoError(InputError):
    """The file is not a usable video (not a video, empty, truncated, no video stream)."""


class Cancelled(VbiError):
    """The caller asked the running analysis to stop (``should_cancel`` returned True)."""


ProgressFn = Callable[[str, float], None]
"""``on_progress(stage, fraction 0..1)`` of a long piece of work (an analysis, a calibration)."""
CancelFn = Callable[[], bool]
"""``should_cancel()``: polled by a long piece of work, which raises :class:`Cancelled` when it is True."""
