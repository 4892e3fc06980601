"""What a wheel installs: the parameter files beside the packages (pyproject's data-files)."""
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_every_parameter_file_is_installed_where_the_package_looks_for_it():
    """A wheel (``pip install hybrid-vtol-sitl``, not editable) has no checkout: every file under
    ``params/`` must be in a data-files entry that puts it at the same place under
    ``share/hybrid-vtol-sitl/params`` (``sitl.physics.params.PARAMS_DIR`` looks there)."""
    data = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["data-files"]
    installed = {}
    for dest, globs in data.items():
        assert dest.startswith("share/hybrid-vtol-sitl/params")
        for g in globs:
            for p in ROOT.glob(g):
                if p.is_file():
                    installed[p.relative_to(ROOT)] = Path(dest) / p.name
    shipped = [p.relative_to(ROOT) for p in (ROOT / "params").rglob("*") if p.is_file()
               and "__pycache__" not in p.parts]
    missing = [str(p) for p in shipped if p not in installed]
    assert not missing, f"not installed by pyproject.toml's [tool.setuptools.data-files]: {missing}"
    for src, dest in installed.items():
        assert dest == Path("share/hybrid-vtol-sitl") / src, (src, dest)
