"""The tag convention of the specimen meshes (the one definition; no imports).

Every mesh of :mod:`meshes` and every triaxial set-up of :mod:`ddfenics.cases.triaxial_loading` uses it:
facets bottom (z = 0), top (z = height) and lateral; cells outside the 48° band (all cells of
a mesh without a band) and inside it (§4.2.1).
"""

BOTTOM, TOP, LATERAL = 1, 2, 3
OUTSIDE, BAND = 1, 2
