"""Moved to :mod:`ddfenics.data.atomic`; this path goes in the next release."""

from ._moved import reexport

reexport(__name__, globals())
