"""package.xml declares every runtime dependency, and nothing else: checked against the imports.

A ``rosdep install --from-paths`` on a stock ROS 2 Jazzy installs what package.xml lists and
nothing more, so an import without an exec_depend fails only there, at run time. This walks
every module of the package with ``ast`` (no import: the nodes need a ROS environment), takes
the top-level name of every absolute import that is not the standard library, maps it to its
rosdep key and compares the two sets both ways.
"""

import ast
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PKG = "reentry_estimator"

# Python libraries by their rosdep keys (ros/rosdistro rosdep/python.yaml). Any other import is
# taken to be a ROS package, whose rosdep key is its own name (rclpy, sensor_msgs, std_srvs,
# ament_index_python, ...). A new third-party library must be added here.
PYTHON_KEYS = {
    "numpy": "python3-numpy",
    "scipy": "python3-scipy",
    "yaml": "python3-yaml",
    "matplotlib": "python3-matplotlib",
    "PIL": "python3-pil",
    "numba": "python3-numba",  # debian and ubuntu, every release (ros/rosdistro#36477, 2023-03)
}

# Imported, but deliberately without an exec_depend: PyPI-only, with no rosdep key at all (see
# the comment in package.xml). setup.py's install_requires and requirements.txt carry them.
PYPI_ONLY = {"fluids", "mcap", "dask", "distributed", "jsbsim"}

# builtin_interfaces and rosgraph_msgs get no allowance: messages/convert.py imports both directly
# (builtin_interfaces.msg.Time, rosgraph_msgs.msg.Clock), so they are ordinary imports here and
# must stay declared (they are not just dependencies of other message packages).


def imports():
    """{top-level name of an absolute, non-stdlib import: [modules importing it]} over the package."""
    found = {}
    for path in sorted((REPO / PKG).rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                names = [node.module]
            else:
                continue  # relative imports: inside the package
            for name in names:
                top = name.split(".")[0]
                if top in sys.stdlib_module_names or top == PKG:
                    continue
                found.setdefault(top, set()).add(str(path.relative_to(REPO)))
    return {name: sorted(where) for name, where in found.items()}


def package_xml():
    """The parsed package.xml, comments kept."""
    parser = ET.XMLParser(target=ET.TreeBuilder(insert_comments=True))
    return ET.parse(REPO / "package.xml", parser).getroot()


def exec_depends(root):
    """Runtime dependencies: exec_depend, and depend (build + exec in format 3)."""
    return [e.text.strip() for tag in ("exec_depend", "depend") for e in root.findall(tag)]


def rosdep_key(name):
    return PYTHON_KEYS.get(name, name)


def test_the_walk_sees_the_package():
    found = imports()
    # A sanity check of the walk itself: one import of each kind it must see.
    assert "rclpy" in found and "numpy" in found and "std_srvs" in found
    assert "builtin_interfaces" in found and "rosgraph_msgs" in found
    assert not any(name in sys.stdlib_module_names for name in found)


def test_no_duplicate_exec_depends():
    deps = exec_depends(package_xml())
    assert len(deps) == len(set(deps)), sorted(d for d in deps if deps.count(d) > 1)


def test_every_import_is_an_exec_depend():
    declared = set(exec_depends(package_xml()))
    missing = {
        rosdep_key(name): where
        for name, where in imports().items()
        if name not in PYPI_ONLY and rosdep_key(name) not in declared
    }
    assert not missing, (
        "imported but not an <exec_depend> of package.xml (a rosdep install would not provide "
        f"them; a Python library needs its rosdep key in PYTHON_KEYS): {missing}"
    )


def test_every_exec_depend_is_imported():
    keys = {rosdep_key(name) for name in imports()}
    stale = sorted(set(exec_depends(package_xml())) - keys)
    assert not stale, f"<exec_depend> of package.xml that no module of {PKG}/ imports: {stale}"


def test_pypi_only_allowance_is_current():
    """The allowance neither hides a declared key nor outlives the import, and package.xml says why."""
    root = package_xml()
    declared = set(exec_depends(root))
    found = imports()
    for name in sorted(PYPI_ONLY):
        assert name in found, f"{name} is no longer imported: drop it from PYPI_ONLY and package.xml's comment"
        assert rosdep_key(name) not in declared and f"python3-{name}" not in declared
    comments = " ".join(node.text for node in root.iter() if node.tag is ET.Comment)
    for name in sorted(PYPI_ONLY):
        assert name in comments, f"package.xml's comment no longer explains why {name} has no exec_depend"
