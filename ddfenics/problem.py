"""Moved to :mod:`ddfenics.solve.problem`; this path goes in the next release."""

from ._moved import reexport

reexport(__name__, globals())
