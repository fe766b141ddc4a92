"""Exceptions raised for user mistakes, with messages that name what is wrong and where."""

from __future__ import annotations


class FormatError(ValueError):
    """A file does not follow its documented format (docs/formats.md).

    The message names the file, the object inside it (data set, array) and the defect.
    """

    def __init__(self, path: object, defect: str, where: str | None = None) -> None:
        self.path = str(path)
        self.where = where
        self.defect = defect
        loc = f"{self.path}" + (f" [{where}]" if where else "")
        super().__init__(f"{loc}: {defect}")


class NonFiniteError(FormatError):
    """A file holds NaN or inf where its format requires finite values (e.g. a response whose
    simulation diverged)."""


class SingularProblemError(ValueError):
    """The stiffness K of the constraint set is singular: the boundary conditions leave rigid-body
    modes free (named in ``free_modes``), or MUMPS found null pivots (``null_pivots``)."""

    def __init__(self, message: str, free_modes: list[str], null_pivots: int | None) -> None:
        self.free_modes = free_modes
        self.null_pivots = null_pivots
        super().__init__(message)


class RunFolderError(ValueError):
    """An output folder cannot be used as asked: it holds files ddfenics did not write, or a
    resume would change the options its results were computed with (the message lists them)."""
