"""Exceptions raised by mocap2joints.

Every error the library raises on bad input derives from :class:`Mocap2JointsError`.
Messages are one line and say *what* was wrong, *where* (file, line, column,
marker, frame) and *how* to fix it; the offending values are kept as attributes so
that callers (the batch runner, the CLI) can report them without parsing text.
"""

from __future__ import annotations

from pathlib import Path

__all__ = [
    "Mocap2JointsError",
    "ConfigError",
    "ModelError",
    "MarkerSetError",
    "FileFormatError",
    "UnitsError",
    "MissingMarkersError",
    "CalibrationError",
    "IKError",
    "NoUsableFramesError",
    "DatasetError",
    "WorkerCrashed",
    "TaskTimeout",
    "OutputError",
    "EstimatorError",
    "NotFittedError",
    "StaticPostureError",
    "DimensionError",
    "one_line",
]


class Mocap2JointsError(Exception):
    """Root of all errors raised by mocap2joints on bad input or impossible requests."""


class ConfigError(Mocap2JointsError, ValueError):
    """A setting has an invalid value (message names the setting and the allowed range)."""


class ModelError(Mocap2JointsError):
    """A URDF cannot be used as a hand model."""


class MarkerSetError(Mocap2JointsError):
    """A marker set is malformed or does not fit the model."""

    def __init__(self, message: str, *, markers: tuple[str, ...] = (), path: Path | None = None):
        super().__init__(message)
        self.markers = tuple(markers)
        self.path = path


class FileFormatError(Mocap2JointsError):
    """A recording or table file cannot be parsed.

    Attributes
    ----------
    path, line, column
        Location of the problem (1-based line and column), ``None`` when unknown.
    """

    def __init__(
        self,
        message: str,
        *,
        path: str | Path | None = None,
        line: int | None = None,
        column: int | str | None = None,
    ):
        where = []
        if path is not None:
            where.append(str(path))
        if line is not None:
            where.append(f"line {line}")
        if column is not None:
            where.append(f"column {column}")
        prefix = ": ".join([", ".join(where)]) + ": " if where else ""
        super().__init__(prefix + message)
        self.path = None if path is None else Path(path)
        self.line = line
        self.column = column


class UnitsError(FileFormatError):
    """Length units are unknown or missing (never guessed)."""


class MissingMarkersError(Mocap2JointsError):
    """Markers required by the marker set are absent from a recording."""

    def __init__(self, message: str, *, missing: tuple[str, ...], path: Path | None = None):
        super().__init__(message)
        self.missing = tuple(missing)
        self.path = path


class CalibrationError(Mocap2JointsError):
    """A reference trial cannot calibrate the model (not still, not extended, ...)."""


class IKError(Mocap2JointsError):
    """Inverse kinematics cannot be set up for the given model and data."""


class NoUsableFramesError(Mocap2JointsError):
    """A trial converted without a single usable (converged) frame: a failed trial."""

    def __init__(self, message: str, *, path: str | Path | None = None):
        super().__init__(f"{path}: {message}" if path is not None else message)
        self.path = path


class DatasetError(Mocap2JointsError):
    """A dataset manifest is invalid; ``problems`` lists every problem found."""

    def __init__(self, message: str, *, problems: tuple[str, ...] = ()):
        super().__init__(message)
        self.problems = tuple(problems)


class WorkerCrashed(Mocap2JointsError):
    """A batch worker process died while running a task."""


class TaskTimeout(Mocap2JointsError):
    """A task ran longer than the batch's per-task time limit; its worker was killed."""


class OutputError(Mocap2JointsError):
    """An output cannot be written safely.

    It would replace one of the command's inputs, it exists and ``--force`` was not
    given, its folder overlaps the input dataset or is a file, another run holds the
    folder's lock, or the file system refused the write (read-only, full).
    """

    def __init__(self, message: str, *, path: Path | str | None = None):
        super().__init__(message)
        self.path = None if path is None else Path(path)


class EstimatorError(Mocap2JointsError):
    """An estimator cannot be fitted or applied (singular or ill-conditioned matrices)."""


class NotFittedError(EstimatorError, ValueError, AttributeError):
    """An estimator was used before ``fit``.

    As in scikit-learn it is also a ``ValueError`` and an ``AttributeError``.
    """


class StaticPostureError(Mocap2JointsError, ValueError):
    """A static posture cannot be taken from a trial (too short, too few usable frames)."""


class DimensionError(Mocap2JointsError, ValueError):
    """Array shapes or names do not match (message names both sides)."""


def _os_hint(errno_: int | None) -> str:
    import errno

    return {errno.ENOSPC: "free some space and re-run",
            errno.EDQUOT: "free some space and re-run",
            errno.EACCES: "check the folder's permissions or choose another output",
            errno.EPERM: "check the folder's permissions or choose another output",
            errno.EROFS: "choose an output on a writable file system",
            errno.ENOTDIR: "a part of the path is a file, not a folder",
            errno.EEXIST: "a part of the path is a file, not a folder"}.get(errno_ or 0,
                                                                             "check the path")


def one_line(exc: BaseException | str) -> str:
    """An exception (or a message) as the one line shown to a user.

    * a library error (:class:`Mocap2JointsError`) or a plain string: its text with
      every run of whitespace (newlines included) made one space;
    * an :class:`OSError` from the environment (read-only folder, full disk, path is
      a file): ``FILE: REASON (what to do)``, e.g. ``out/t.csv: Permission denied
      (check the folder's permissions or choose another output)``;
    * anything else: ``TypeName: text``.
    """
    if isinstance(exc, str):
        return " ".join(exc.split())
    text = " ".join(str(exc).split())
    if isinstance(exc, Mocap2JointsError):
        return text or type(exc).__name__
    if isinstance(exc, OSError) and exc.strerror:
        where = exc.filename if exc.filename is not None else "a file"
        return f"{where}: {' '.join(exc.strerror.split())} ({_os_hint(exc.errno)})"
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__
