"""The habits, as tests: ruff's lint and format, the import contracts, the typed public API.

Run from the source tree (these read code, not the installed copy): the tools are pinned in
requirements.txt and found beside the interpreter, so a missing one fails here instead of skipping.
The contracts (``.importlinter``) are the architecture: core at the bottom with no rclpy, bag and
messages below the nodes, the nodes reaching the physics only through the core's entry points.
"""

import ast
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PKG = "reentry_estimator"
BIN = Path(sys.executable).parent
TYPED = ("core", "bag", "messages")  # the layers whose public API is annotated and type-checked
UNTYPED = ("core/kernels",)  # numba kernels: typed by their compiled signatures instead


def tool(name, *args, cwd=REPO, env=None):
    """Run a pinned tool from the venv; its output in the failure message."""
    exe = BIN / name
    assert exe.exists(), f"{exe} missing: `make venv` installs it (requirements.txt)"
    return subprocess.run([str(exe), *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=300)


def test_ruff_check():
    result = tool("ruff", "check", "--no-cache", PKG, "test", "bench")
    assert result.returncode == 0, result.stdout + result.stderr


def test_ruff_format():
    result = tool("ruff", "format", "--no-cache", "--check", PKG, "test", "bench")
    assert result.returncode == 0, result.stdout + result.stderr


def _lint_imports(root):
    env = dict(os.environ, PYTHONPATH=str(root))
    return tool("lint-imports", "--config", str(root / ".importlinter"), "--no-cache", cwd=root, env=env)


def test_import_contracts():
    result = _lint_imports(REPO)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "0 broken" in result.stdout, result.stdout


@pytest.mark.parametrize(
    ("module", "line", "contract"),
    [
        ("core/units.py", "from ..nodes import run", "core"),
        ("core/units.py", "import rclpy", "core"),
        ("bag/cdr.py", "from ..nodes import run", "bag"),
        ("messages.py", "from .nodes import run", "messages"),
        ("nodes/simulator.py", "from ..core import flight_models", "nodes"),
    ],
)
def test_import_contracts_can_fail(tmp_path, module, line, contract):
    """A deliberately wrong import in a copy of the package breaks the contract that forbids it."""
    shutil.copytree(REPO / PKG, tmp_path / PKG, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(REPO / ".importlinter", tmp_path / ".importlinter")
    target = tmp_path / PKG / module
    if not target.exists():  # messages may be a package
        target = tmp_path / PKG / module.removesuffix(".py") / "__init__.py"
        line = line.replace("from .", "from ..")
    target.write_text(target.read_text(encoding="utf-8") + f"\n{line}  # noqa\n", encoding="utf-8")
    result = _lint_imports(tmp_path)
    broken = [line for line in result.stdout.splitlines() if line.rstrip().endswith(" BROKEN")]
    assert result.returncode != 0 and any(line.startswith(contract) for line in broken), result.stdout


def test_mypy():
    paths = [f"{PKG}/{p}" if (REPO / PKG / p).is_dir() else f"{PKG}/{p}.py" for p in TYPED]
    result = tool("mypy", "--cache-dir", str(REPO / "build" / "mypy_cache"), *paths)
    assert result.returncode == 0, result.stdout + result.stderr


def _public_functions(path):
    """(name, line, what is missing) of each public function or method of public classes in a module."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))

    def walk(body, owner=""):
        for node in body:
            if isinstance(node, ast.ClassDef) and not node.name.startswith("_"):
                yield from walk(node.body, f"{node.name}.")
            elif isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                if node.name.startswith("_") and node.name != "__init__":
                    continue
                a = node.args
                args = a.posonlyargs + a.args + a.kwonlyargs + [x for x in (a.vararg, a.kwarg) if x]
                if (
                    owner
                    and args
                    and args[0].arg in ("self", "cls")
                    and not any(isinstance(d, ast.Name) and d.id == "staticmethod" for d in node.decorator_list)
                ):
                    args = args[1:]
                missing = [x.arg for x in args if x.annotation is None]
                if node.returns is None and node.name != "__init__":
                    missing.append("return")
                if missing:
                    yield f"{owner}{node.name}", node.lineno, missing

    yield from walk(tree.body)


def test_public_api_annotated():
    root = REPO / PKG
    gaps = []
    for layer in TYPED:
        files = [root / f"{layer}.py"] if (root / f"{layer}.py").exists() else sorted((root / layer).rglob("*.py"))
        for path in files:
            rel = path.relative_to(root).as_posix()
            if any(rel.startswith(u) for u in UNTYPED):
                continue
            gaps += [f"{rel}:{line} {name}: {', '.join(m)}" for name, line, m in _public_functions(path)]
    assert not gaps, "public functions without annotations:\n" + "\n".join(gaps)
