"""The documentation builds: docs/tutorial.md is its literate script's, and the API reference
(pdoc, scripts/build_docs.py) builds without a warning."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))

from literate import to_markdown  # noqa: E402


@pytest.mark.parametrize("script, markdown", [("tutorial_plate.py", "tutorial.md"),
                                              ("tutorial_cyclic.py", "tutorial_cyclic.md")])
def test_tutorial_markdown_is_made_from_the_script(script, markdown):
    source = ROOT / "workflows" / script
    assert (ROOT / "docs" / markdown).read_text() == to_markdown(source.read_text(), f"workflows/{script}"), \
        f"docs/{markdown} is out of date: run `make docs` (or scripts/literate.py)"


def test_literate_cells():
    md = to_markdown("import os\n# %% [markdown]\n# # Title\n#\n# text\n# %%\nx = 1\n", "s.py")
    assert md.split("\n", 1)[1] == "\n```python\nimport os\n```\n\n# Title\n\ntext\n\n```python\nx = 1\n```\n"
    with pytest.raises(ValueError, match="s.py:3: a markdown cell holds comment lines only"):
        to_markdown("# %% [markdown]\n# text\nx = 1\n", "s.py")


def test_api_reference_builds_without_warnings(tmp_path):
    """In a subprocess: the build resolves the packages' lazy names into their module dicts."""
    p = subprocess.run([sys.executable, str(ROOT / "scripts" / "build_docs.py"), "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert p.returncode == 0 and not p.stderr.strip(), p.stderr[-3000:]
    for page in ("index.html", "ddfenics.html", "ddfenics/fem/tagging.html", "ddfenics/data/tables.html",
                 "ddfenics/solve/solver.html", "meshes/cylinder.html", "micro_yade/jobs.html"):
        assert (tmp_path / page).stat().st_size > 1000, page
    assert not (tmp_path / "micro_yade" / "cell").exists()
    top = (tmp_path / "ddfenics.html").read_text()
    for name in ("tag_facets", "LinearElasticFE", "metric_from_data", "MaterialDataSet"):
        assert f'id="{name}"' in top, name
    assert "values_from" in (tmp_path / "ddfenics/fem/material_points.html").read_text()
