"""The assembled method: the data-driven problem and its alternating-projection solver.

- :mod:`.problem`: :class:`~.problem.DDProblem`, the mesh, conditions, data and projections;
- :mod:`.solver`: :class:`~.solver.DDSolver`, the load steps of paper §2.1-2.2;
- :mod:`.reference`: the linear elastic FE reference and the error norms;
- :mod:`.run`: one DD simulation written to a run folder.

Imports every layer below: :mod:`ddfenics.output`, :mod:`ddfenics.fem`,
:mod:`ddfenics.method`, :mod:`ddfenics.data`.
"""
