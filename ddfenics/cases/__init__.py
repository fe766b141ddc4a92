"""Workflow cases assembled from the library (mesh, conditions, DD runs, figures).

- :mod:`.triaxial_loading`: the triaxial test of paper §4.1/§4.2, its load schedule and
  boundary conditions;
- :mod:`.triaxial`: the triaxial test of paper §4.2 for the adaptive loop, whatever the oracle.

Unlike :mod:`ddfenics.sampling`, which only reads files, these need dolfinx.
"""
