import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


# pytester (tests/kit/) and the test kit's fixtures (sitl, gcs, sitl_factory), the latter also when the
# package is not installed with its pytest11 entry point (which has this name: not loaded twice)
pytest_plugins = ["sitl_testing.plugin", "pytester"]
