import re
import tomllib
from importlib import metadata
from pathlib import Path

import pggbench

ROOT = Path(__file__).resolve().parent.parent


def test_the_installed_version_is_the_package_s():
    # pyproject.toml states no version of its own: setuptools reads pggbench.__version__
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert "version" not in project and "version" in project["dynamic"]
    assert re.fullmatch(r"\d+\.\d+\.\d+", pggbench.__version__)
    assert metadata.version("pggbench") == pggbench.__version__


def test_py_typed_ships_with_the_package():
    assert (Path(pggbench.__file__).parent / "py.typed").is_file()
    setuptools = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert "py.typed" in setuptools["package-data"]["pggbench"]
