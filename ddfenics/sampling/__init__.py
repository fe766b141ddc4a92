"""Adaptive goal-oriented data sampling (paper §3, §4.1, §4.2.4-4.2.5).

- :mod:`.coverage`: which elements the data set covers poorly (local or path distances).
- :mod:`.clustering`: DBSCAN of their mechanical states or paths, and one representative per
  cluster.
- :mod:`.experiments`: representatives turned into loading paths for the lower-scale models.
- :mod:`.expansion`: responses appended to the data sets, with provenance, without duplicates.
- :mod:`.orchestrator`: the loop DD simulation -> analysis -> experiments -> expansion, on disk
  and resumable.
- :mod:`.consistency`: the check of any DD solution against the oracle along its own strain
  paths (``consistency_error`` of every iteration).
"""
