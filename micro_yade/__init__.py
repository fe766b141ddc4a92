"""micro_yade: YADE periodic unit cells as lower-scale "oracles" (paper §4.2.2-4.2.5).

Two halves that never import each other's interpreter:

* :mod:`micro_yade.cell` runs *inside* YADE's own Python (3.11): packings, consolidation,
  mixed strain/stress control, energies. It never imports dolfinx or ddfenics.
* the host side (this package's other modules, Python >= 3.12) writes job specs, launches
  ``yade`` subprocesses with their remote servers disabled, validates the results with
  :class:`ddfenics.data.response.ResponsePath` and runs campaigns on a local pool, any
  ``concurrent.futures.Executor`` or a Dask cluster (:mod:`.cluster`), with no file system
  shared with the workers. It never imports YADE. What the workers execute
  (:mod:`.runner`, :mod:`.lock`) imports neither ddfenics nor dolfinx.

This ``__init__`` imports nothing eagerly, so that YADE's Python can import
``micro_yade.cell`` (and the ``-L micro_yade.cell.noremote`` hook) without the host stack.
"""

import importlib

__all__ = ["YadeUnitCellOracle", "JobError", "DivergenceError", "CampaignError", "ClusterError",
           "SpecError", "JobResult", "write_job", "run_job", "finished_result", "run_jobs",
           "append_to_dataset", "default_executor", "connect"]

_LAZY = {
    "YadeUnitCellOracle": "oracle", "JobError": "errors", "DivergenceError": "errors",
    "CampaignError": "errors", "ClusterError": "errors", "SpecError": "errors",
    "JobResult": "jobs", "connect": "cluster",
    "write_job": "jobs", "run_job": "jobs", "finished_result": "jobs", "run_jobs": "campaign",
    "append_to_dataset": "campaign", "default_executor": "campaign",
}


def __getattr__(name):
    if name in _LAZY:
        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module 'micro_yade' has no attribute {name!r}")
