"""The library's public API (issue 20 part 4): ``locoharv.planning``, ``locoharv.perception``
and ``locoharv.sim`` export documented names, the examples import only those, and the core
install (no extras) imports them all.
"""

from __future__ import annotations

import ast
import importlib
import inspect
import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path
from typing import Any

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = REPO_ROOT / "examples"
API_PACKAGES = ("locoharv.planning", "locoharv.perception", "locoharv.sim")
# Import names of every optional extra's packages: the core install has none of them.
EXTRA_MODULES = (
    "onnxruntime",  # detector
    "serial",  # servos
    "velodyne_decoder",  # lidar
    "bosdyn",  # spot
    "pyrealsense2",  # realsense
    "ray",  # scale
    "viser",  # console
    "playwright",
    "ultralytics",  # train
    "torch",
    "pydrake",  # bench
    "mink",
    "pytracik",
    "pyoctomap",
)
# Extras whose packages the test extra must pull, so CI exercises them (train is run by its
# own command, not the suite).
EXTRAS_IN_TEST = (
    "detector", "servos", "lidar", "spot", "realsense", "console", "scale", "bench",
)  # fmt: skip


def _requirement_name(requirement: str) -> str:
    return re.split(r"[\s<>=!~;\[]", requirement, maxsplit=1)[0].lower().replace("_", "-")


def _pyproject() -> dict[str, Any]:
    return tomllib.loads((REPO_ROOT / "pyproject.toml").read_text())


@pytest.mark.parametrize("package", API_PACKAGES)
def test_every_public_name_is_exported_documented_and_defined_once(package: str) -> None:
    module = importlib.import_module(package)
    assert module.__doc__ and len(module.__doc__.splitlines()) > 3, f"{package}: no docstring"
    names = module.__all__
    assert len(set(names)) == len(names), f"{package}.__all__ repeats a name"
    for name in names:
        obj = getattr(module, name)  # AttributeError: __all__ names a missing object
        if inspect.isclass(obj) or inspect.isfunction(obj):
            home = importlib.import_module(obj.__module__)
            assert obj.__module__.startswith(package + "."), (name, obj.__module__)
            assert name in getattr(home, "__all__", ()), f"{name} is not public in {home}"
            assert inspect.getdoc(obj), f"{package}.{name} has no docstring"


def _example_imports() -> list[tuple[str, str, str]]:
    """(example, module, name) for every ``from locoharv... import name`` in examples/."""
    found = []
    for path in sorted(EXAMPLES.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("locoharv"):
                found += [(path.name, node.module, alias.name) for alias in node.names]
            elif isinstance(node, ast.Import):
                assert not any(a.name.startswith("locoharv.") for a in node.names), path.name
    return found


def test_examples_import_only_public_names() -> None:
    imports = _example_imports()
    assert imports, "the examples import nothing from locoharv"
    for example, module_name, name in imports:
        module = importlib.import_module(module_name)
        if inspect.ismodule(getattr(module, name, None)):
            assert not name.startswith("_"), (example, module_name, name)
            continue
        package = next((p for p in API_PACKAGES if module_name.startswith(p)), None)
        public = importlib.import_module(package).__all__ if package else module.__all__
        assert name in public, f"{example}: {module_name}.{name} is not in the public API"


def test_the_core_install_leaves_the_detector_and_hardware_stacks_to_extras() -> None:
    project = _pyproject()["project"]
    core = {_requirement_name(r) for r in project["dependencies"]}
    extras = project["optional-dependencies"]
    assert not core & {"onnxruntime", "pyserial", "bosdyn-client", "pyrealsense2"}, core
    assert {_requirement_name(r) for r in extras["detector"]} == {"onnxruntime"}
    assert {_requirement_name(r) for r in extras["servos"]} == {"pyserial"}
    test = {_requirement_name(r) for r in extras["test"]}
    for extra in EXTRAS_IN_TEST:
        missing = {_requirement_name(r) for r in extras[extra]} - test
        assert not missing, f"the test extra lacks the {extra} extra's {sorted(missing)}"


# Runs in a fresh interpreter with every extra's modules made unimportable, as in a core install.
_CORE_PROBE = """
import importlib.abc, sys
BLOCKED = set(sys.argv[1].split(","))

class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)

sys.meta_path.insert(0, Block())
import locoharv.perception, locoharv.planning, locoharv.sim
from locoharv.cli import build_parser
from locoharv.errors import MissingExtraError
build_parser()
from locoharv.drivers.lx16a_bus import Lx16aBus
from locoharv.perception import OnnxSegmenter
for make, extra in ((OnnxSegmenter, "detector"), (lambda: Lx16aBus("/dev/null"), "servos")):
    try:
        make()
    except MissingExtraError as exc:
        assert f"locoharv[{extra}]" in str(exc), exc
    else:
        raise AssertionError(f"no MissingExtraError for the {extra} extra")
print("core ok")
"""


def test_public_api_and_cli_import_without_any_extra() -> None:
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    done = subprocess.run(
        [sys.executable, "-c", _CORE_PROBE, ",".join(EXTRA_MODULES)],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
        check=False,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert "core ok" in done.stdout
