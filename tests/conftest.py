import sys
from pathlib import Path

import ddfenics  # noqa: F401  (loads MPI before any test module imports dolfinx)

sys.path.insert(0, str(Path(__file__).parent))
