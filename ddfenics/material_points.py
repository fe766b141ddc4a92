"""Moved to :mod:`ddfenics.fem.material_points`; this path goes in the next release."""

from ._moved import reexport

reexport(__name__, globals())
