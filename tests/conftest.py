import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def _kit_plugin_installed() -> bool:
    """Whether pytest loads the test kit's plugin by itself (the package installed with its pytest11
    entry point, plugin autoloading on); otherwise this conftest loads it for the project's tests."""
    import os
    from importlib.metadata import entry_points
    if os.environ.get("PYTEST_DISABLE_PLUGIN_AUTOLOAD"):
        return False
    return any(ep.value == "sitl_testing.plugin" for ep in entry_points(group="pytest11"))


if not _kit_plugin_installed():
    pytest_plugins = ["sitl_testing.plugin"]
