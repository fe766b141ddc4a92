"""Moved to :mod:`ddfenics.output.results_writer`; this path goes in the next release."""

from ._moved import reexport

reexport(__name__, globals())
