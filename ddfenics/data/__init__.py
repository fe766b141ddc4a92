"""The data layer: material data sets and the files that hold them (no dolfinx, no MPI).

- :mod:`.notation`: Mandel storage of strain and stress, and the invariants;
- :mod:`.dataset`: :class:`~.dataset.MaterialDataSet`, its HDF5 files, batches and provenance;
- :mod:`.tables`: CSV, NPY and NPZ tables of strain-stress points;
- :mod:`.loading_path`, :mod:`.response`: the lower-scale experiments' input and output;
- :mod:`.lab_data`: laboratory histories with free energy and dissipation (paper §2.2);
- :mod:`.atomic`, :mod:`.journal`: atomic writes and the write-ahead journal.

Imports :mod:`ddfenics.errors` only.
"""
