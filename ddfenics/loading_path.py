"""Moved to :mod:`ddfenics.data.loading_path`; this path goes in the next release."""

from ._moved import reexport

reexport(__name__, globals())
