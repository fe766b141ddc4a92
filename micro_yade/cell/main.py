"""Entry point of a unit-cell job inside YADE.

    PYTHONPATH=<repo> yade -j1 -n -x -L micro_yade.cell.noremote micro_yade/cell/main.py JOB

``JOB`` is a job-spec JSON file (docs/formats.md, "Unit-cell job"); relative file names in
it are taken relative to its folder. The job always writes its status file (atomically),
whatever happens, and exits with the code of its outcome
(:data:`micro_yade.cell.spec.EXIT_CODES`, shared with the host): 0 done, 1 unexpected error,
2 invalid job/path/cell file, 3 diverged, 4 infeasible (void ratio or stress target
unreachable), 5 remote servers not disabled, 6 wall-clock limit reached
(:mod:`micro_yade.cell.guard`; rows done are kept).

The job dies with the process that launched it and stops at its own wall-clock limit
(:mod:`micro_yade.cell.guard`, set up before anything else).
"""

import json
import os
import sys
import time
import traceback

from micro_yade.cell.spec import EXIT_CODES


def _remote_disabled() -> bool:
    """True if the ``-L micro_yade.cell.noremote`` hook replaced yade.remote.runServers."""
    hook = sys.modules.get("micro_yade.cell.noremote")
    remote = sys.modules.get("yade.remote")
    return bool(hook and hook.ACTIVE and remote and remote.runServers is hook.no_servers)


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print("usage: yade -j1 -n -x -L micro_yade.cell.noremote main.py JOB.json",
              file=sys.stderr)
        return EXIT_CODES["spec"]
    job_file = os.path.abspath(argv[0])
    folder = os.path.dirname(job_file)
    status_file = os.path.join(folder, "status.json")
    t0 = time.time()
    status = {"status": "error", "kind": "error", "message": "", "job": job_file}

    from micro_yade.cell import guard
    from micro_yade.cell.pathio import write_json

    def finish(kind, message="", result=None):
        status.update({"status": "ok" if kind == "ok" else "error", "kind": kind,
                       "message": message, "wall_time_s": time.time() - t0})
        if result is not None:
            status["result"] = result
        try:
            write_json(status_file, status)
        except OSError as exc:
            print(f"cannot write status file {status_file}: {exc}", file=sys.stderr)
        if message:
            print(f"micro_yade job {kind}: {message}", file=sys.stderr)
        return EXIT_CODES[kind]

    limit = guard.start(lambda: finish("timeout", "the job reached its wall-clock limit and "
                                                  "did not stop; the process was ended"))

    if not _remote_disabled():
        return finish("ports", "YADE's remote servers are not disabled: run with "
                               "'-L micro_yade.cell.noremote' (ports 9000/21000 would be open)")
    from micro_yade.cell.spec import SpecError, normalise_job
    try:
        with open(job_file) as fh:
            raw = json.load(fh)
        job = normalise_job(raw)
    except (OSError, json.JSONDecodeError) as exc:
        return finish("spec", f"cannot read job file {job_file}: {exc}")
    except SpecError as exc:
        return finish("spec", str(exc))
    paths = {k: v if os.path.isabs(v) else os.path.join(folder, v)
             for k, v in job["files"].items()}
    status_file = paths["status"]
    status["task"] = job["task"]

    import yade
    from micro_yade.cell.driver import Diverged
    from micro_yade.cell.loading import CellMismatch, run_path
    from micro_yade.cell.pathio import PathError
    from micro_yade.cell.prepare import Infeasible, prepare

    def log(msg):
        print(f"[micro_yade {time.time() - t0:7.1f}s] {msg}", flush=True)

    status["yade_version"] = yade.config.version
    try:
        if job["task"] == "prepare":
            facts = prepare(job, paths, log)
            write_json(paths["cell_info"], {"cell": job["cell"], "facts": facts})
            return finish("ok", result=facts)
        result = run_path(job, paths, log)
        return finish("ok", result=result)
    except (PathError, CellMismatch, FileNotFoundError) as exc:
        return finish("spec", str(exc))
    except guard.TimeLimit:
        return finish("timeout", f"the job reached its wall-clock limit of {limit:g} s and "
                                 f"stopped (rows done kept)")
    except Diverged as exc:
        return finish("diverged", str(exc))
    except Infeasible as exc:
        return finish("infeasible", str(exc))
    except Exception as exc:  # noqa: BLE001 - reported with its traceback in the status
        status["traceback"] = traceback.format_exc()[-4000:]
        return finish("error", f"{type(exc).__name__}: {exc}")


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
