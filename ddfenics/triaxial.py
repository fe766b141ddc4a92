"""Moved to :mod:`ddfenics.cases.triaxial_loading`; this path goes in the next release."""

from ._moved import reexport

reexport(__name__, globals())
