"""Moved to :mod:`ddfenics.fem.rigid_modes`; this path goes in the next release."""

from ._moved import reexport

reexport(__name__, globals())
