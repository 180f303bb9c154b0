"""One exception type per kind of user mistake.

Every error a user can cause is a :class:`UavcoverError`: its ``str()`` is one line that
names the file (``path``), the key, layer or column (``field``) and what was expected.
The CLI prints that line and exits non-zero; ``--verbose`` adds the traceback.
"""

from __future__ import annotations

from os import PathLike


class UavcoverError(Exception):
    """Base class of every user-facing error.

    Parameters
    ----------
    message:
        What is wrong and what was expected, e.g. ``"column 'GEOID' missing; columns
        present: ['tractce10', 'geometry']"``.
    path:
        The file (or directory) the problem was found in, if any.
    field:
        The key, layer, column or table the problem concerns, if any.
    """

    kind = "error"

    def __init__(
        self,
        message: str,
        *,
        path: str | PathLike[str] | None = None,
        field: str | None = None,
    ) -> None:
        self.message = message
        self.path = None if path is None else str(path)
        self.field = field
        super().__init__(message)

    def __str__(self) -> str:
        where = []
        if self.path:
            where.append(self.path)
        if self.field:
            where.append(self.field)
        prefix = ": ".join(where)
        text = f"{prefix}: {self.message}" if prefix else self.message
        return " ".join(text.split())  # always one line


class ConfigError(UavcoverError):
    """A scenario file is malformed: unknown key, wrong type, value out of range."""

    kind = "config error"


class InputError(UavcoverError):
    """An input data file is missing, unreadable or does not hold what is expected."""

    kind = "input error"


class SchemaError(UavcoverError):
    """A table does not meet the dataset contract (``field`` is ``table.column``)."""

    kind = "schema error"


class InstanceError(UavcoverError):
    """A planning instance is inconsistent (ids out of range, D < 1, H > K, ...)."""

    kind = "instance error"


class SolverError(UavcoverError):
    """A solver failed, or hit its limit without any feasible plan."""

    kind = "solver error"


class PublishError(UavcoverError):
    """A dataset could not be published (unwritable root, disk full, lock held)."""

    kind = "publish error"
