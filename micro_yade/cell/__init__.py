"""Code that runs inside YADE's Python 3.11 (never imports dolfinx or ddfenics).

* :mod:`.spec`     job-spec defaults and validation (pure Python; shared with the host)
* :mod:`.control`  the mixed-control target rule of a loading path (numpy; shared with the host)
* :mod:`.pathio`   loading-path reader, response/JSON writers (json + numpy)
* :mod:`.noremote` ``yade -L`` hook that keeps YADE from opening network ports
* :mod:`.guard`    the job dies with its host and stops at its own wall-clock limit
* :mod:`.packing`  loose periodic packings: spheres, clumps, level-set superellipsoids
* :mod:`.driver`   one DEM step: spin-free velGrad, stress servo, energy accounts
* :mod:`.prepare`  consolidation to p0, target void ratio, test friction, saved cell
* :mod:`.loading`  mixed-control loading path and the recorded response
* :mod:`.main`     the job entry point (``yade ... main.py job.json``)

Only :mod:`.spec`, :mod:`.control`, :mod:`.pathio`, :mod:`.noremote` and :mod:`.guard` may be
imported outside YADE.
"""
