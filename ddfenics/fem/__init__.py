"""The finite-element layer: the method's global step on dolfinx (paper §2.1).

- :mod:`.fem_utils`: quadrature spaces, Mandel strain, gathering of Gauss-point rows;
- :mod:`.bcs`, :mod:`.boundary`: boundary and body loads, and their dolfinx forms;
- :mod:`.tagging`: tags of facets and cells;
- :mod:`.rigid_modes`: rigid-body modes and near-null spaces;
- :mod:`.material_points`: the Gauss points and their values;
- :mod:`.constraint`: the projection onto the constraint set (eq. 10a).

Imports :mod:`ddfenics.method` and :mod:`ddfenics.data`.
"""
