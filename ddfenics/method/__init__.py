"""The method's local step: distances and projections onto the data (paper §2.1-2.2; no dolfinx).

- :mod:`.metric`: the norm of the phase space (eq. 3);
- :mod:`.search`: nearest-neighbour back-ends;
- :mod:`.states`: the material states of the Gauss points;
- :mod:`.projection`: the projection interface and the nearest data point (eq. 10b);
- :mod:`.convex`: local convex combinations of history states;
- :mod:`.admissible`, :mod:`.candidates`: the admissible set of history-dependent data (eq. 17);
- :mod:`.accelerated`: the accelerated update of the material states.

Imports :mod:`ddfenics.data`.
"""
