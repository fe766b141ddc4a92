"""Moved to :mod:`ddfenics.fem.fem_utils`; this path goes in the next release."""

from ._moved import reexport

reexport(__name__, globals())
