"""Build the HTML API reference from the docstrings with pdoc (pinned in pyproject.toml).

Documents the packages ``ddfenics`` and ``meshes`` and the host side of ``micro_yade``
(``micro_yade.cell`` runs inside YADE's own Python and is left out). Docstrings are read in
the numpy format, with the reST roles (:class:, :func:, ...) the code uses. Any warning
while importing the modules or rendering them (a broken reference, an annotation that does
not resolve, a module that fails to import) fails the build: the script prints them and
exits with status 1. ``make docs`` runs it; so does the test suite (tests/test_docs.py).

    .venv/bin/python scripts/build_docs.py --out out/docs/api
"""

from __future__ import annotations

import argparse
import importlib
import os
import pkgutil
import sys
import warnings
from pathlib import Path

# A dependency asks platform.processor() (`uname -p`) at import; pdoc refuses subprocesses
# during imports unless allowed, and says so with a warning.
os.environ.setdefault("PDOC_ALLOW_EXEC", "1")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
PACKAGES = ("ddfenics", "meshes", "micro_yade")
from ddfenics._moved import MOVED  # noqa: E402  (the old paths of moved modules: shims that warn)

EXCLUDED = ("micro_yade.cell", *MOVED)


def _expose(package) -> None:
    """Prepare a package for pdoc, in this process only. Its public names load lazily (a
    module ``__getattr__``), which pdoc does not call, so they are resolved into the module
    dict; and pdoc lists only the submodules named in ``__all__``, which names the API, so
    the submodules are added to it (``from package import *`` is not affected elsewhere)."""
    public = list(getattr(package, "__all__", ()))
    for attr in public:
        setattr(package, attr, getattr(package, attr))
    subs = [m.name for m in pkgutil.iter_modules(package.__path__)
            if not m.name.startswith("_") and f"{package.__name__}.{m.name}" not in EXCLUDED]
    if public:
        package.__all__ = public + [m for m in subs if m not in public]
    for m in subs:
        sub = importlib.import_module(f"{package.__name__}.{m}")
        if hasattr(sub, "__path__"):
            _expose(sub)


def build(out: Path) -> list[str]:
    """Render the reference into ``out``; returns the warnings (empty: a clean build)."""
    import ddfenics  # noqa: F401  (MPI before dolfinx, as in every entry point)
    import pdoc
    import pdoc.render

    pdoc.render.configure(docformat="numpy", show_source=False, search=True,
                          footer_text=f"ddfenics {ddfenics.__version__}")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for name in PACKAGES:
            _expose(importlib.import_module(name))
        pdoc.pdoc(*PACKAGES, *(f"!{m}" for m in EXCLUDED), output_directory=out)
    return [f"{w.filename}:{w.lineno}: {w.category.__name__}: {w.message}" for w in caught]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "docs" / "api")
    args = ap.parse_args()
    from ddfenics.output.runfolder import claim, exit_on_refusal
    with exit_on_refusal():          # a new or empty folder, or one it wrote before (docs/reliability.md)
        claim(args.out)
    problems = build(args.out)
    for p in problems:
        print(p, file=sys.stderr)
    if problems:
        print(f"build_docs: {len(problems)} warning(s); the reference in {args.out} is incomplete", file=sys.stderr)
        return 1
    print(f"build_docs: API reference in {args.out / 'index.html'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
