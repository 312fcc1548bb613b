"""The package's shape: no module imports another module's private name, and the command line's help loads no
numeric stack (the import contracts themselves are checked by lint-imports in CI)."""

import ast
import subprocess
import sys
from pathlib import Path

import jointvision

SRC = Path(jointvision.__file__).parent


def _module(path: Path) -> str:
    parts = list(path.relative_to(SRC.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imported(path: Path, node: ast.ImportFrom) -> str:
    if not node.level:
        return node.module or ""
    base = _module(path).split(".")
    if path.name != "__init__.py":
        base = base[:-1]
    base = base[: len(base) - node.level + 1]
    return ".".join(base + ([node.module] if node.module else []))


def test_no_private_name_imported_from_another_module():
    found = []
    for path in sorted(SRC.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom):
                target = _imported(path, node)
                for alias in node.names:
                    private = alias.name.startswith("_") and not alias.name.startswith("__")
                    if target.startswith("jointvision") and private and target != _module(path):
                        found.append(f"{_module(path)} imports {target}.{alias.name}")
    assert found == []


def test_the_checker_sees_a_private_import(tmp_path):
    # the test above would pass on a tree it cannot read: show it finds one
    mod = tmp_path / "m.py"
    mod.write_text("from jointvision.io.decode import _x\n")
    node = ast.parse(mod.read_text()).body[0]
    assert isinstance(node, ast.ImportFrom) and node.names[0].name == "_x"
    assert _imported(SRC / "io" / "sources.py", ast.parse("from .decode import _x").body[0]) == "jointvision.io.decode"


HEAVY = ("numpy", "cv2", "scipy", "numba", "matplotlib")
PROBE = """
import sys
from jointvision.cli import app
try:
    app(sys.argv[1:], prog_name="jointvision", standalone_mode=False)
except SystemExit:
    pass
print("LOADED:" + ",".join(m for m in {heavy!r} if m in sys.modules))
"""


def _loaded(*args: str) -> str:
    code = PROBE.format(heavy=HEAVY)
    res = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=120,
                         check=True)
    return res.stdout.rsplit("LOADED:", 1)[1].strip()


def test_help_and_version_load_no_numeric_stack():
    for args in (["--help"], ["--version"], ["track", "--help"], ["calibrate", "--help"], ["experiment", "discrete",
                                                                                            "--help"]):
        assert _loaded(*args) == "", args


def test_a_command_loads_what_it_uses():
    # the probe is not blind: running a command does load numpy
    assert "numpy" in _loaded("camera-check", "/nonexistent.yaml").split(",")


def test_the_light_constants_the_command_line_reads_agree_with_their_modules():
    # the command line reads the scene names and the default dictionary without loading the renderer or OpenCV
    from jointvision import markers, sim
    from jointvision.joint.model import JointModel
    from jointvision.sim.scenes import SCENES

    assert sim.SCENE_NAMES == tuple(SCENES)
    assert JointModel().dictionary == markers.DEFAULT_DICTIONARY


def test_only_the_simulator_loads_the_renderer():
    # a command on real images or devices needs no renderer: the app modules load it when a simulated source,
    # rig or camera is asked for ('bench' renders its videos)
    code = ("import importlib, sys\n"
            "for m in ('inputs', 'joint', 'track', 'live', 'plan', 'demo', 'calibrate', 'prints', 'reports', 'lab',"
            " 'batch'):\n"
            "    importlib.import_module('jointvision.app.' + m)\n"
            "print('LOADED:' + str('jointvision.sim.render' in sys.modules))\n"
            "importlib.import_module('jointvision.app.bench')\n"
            "print('LOADED:' + str('jointvision.sim.render' in sys.modules))\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert [line for line in res.stdout.split() if line.startswith("LOADED:")] == ["LOADED:False", "LOADED:True"]
