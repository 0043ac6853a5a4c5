"""Packaging: what `pip install .` and `colcon build` put where ROS looks.

These run after the Makefile's set-up (`make test`), against the copy that
`pip install .` put in the venv (sys.prefix, which is $VIRTUAL_ENV there).
No rclpy needed. The colcon test builds a copy of the source tree in a tmp
dir, so no build/, install/ or log/ lands in the repo.
"""

import filecmp
import importlib.metadata
import importlib.util
import os
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

PKG = "reentry_estimator"
REPO = Path(__file__).resolve().parents[1]
PREFIX = Path(sys.prefix).resolve()

# Top-level entries of the repo that are outputs or tooling, not package source.
NOT_SOURCE = {".git", ".venv", "build", "install", "log", "out", ".pytest_cache"}


def console_scripts():
    eps = importlib.metadata.distribution(PKG).entry_points
    names = sorted(ep.name for ep in eps if ep.group == "console_scripts")
    assert names, "the installed distribution declares no console_scripts"
    return names


def source_configs():
    return sorted(p.name for p in (REPO / "config").glob("*.yaml"))


def check_share_tree(prefix):
    """The share/ files that both install paths must produce under prefix."""
    share = prefix / "share" / PKG
    marker = prefix / "share" / "ament_index" / "resource_index" / "packages" / PKG
    assert marker.is_file(), f"ament index marker missing: {marker}"
    assert filecmp.cmp(share / "package.xml", REPO / "package.xml", shallow=False)
    installed = sorted(p.name for p in (share / "config").glob("*.yaml"))
    assert installed == source_configs()
    for name in installed:
        assert filecmp.cmp(share / "config" / name, REPO / "config" / name, shallow=False), (
            f"config/{name} differs from the source"
        )


def test_share_directory_resolves_into_the_venv():
    from ament_index_python.packages import get_package_share_directory

    assert "AMENT_PREFIX_PATH" in os.environ, "run through `make test`"
    if "VIRTUAL_ENV" in os.environ:
        assert Path(os.environ["VIRTUAL_ENV"]).resolve() == PREFIX
    share = Path(get_package_share_directory(PKG)).resolve()
    assert share == PREFIX / "share" / PKG


def test_share_tree_matches_the_source():
    check_share_tree(PREFIX)


def test_tests_import_the_installed_copy_and_it_is_current():
    spec = importlib.util.find_spec(PKG)
    installed = Path(spec.origin).resolve().parent
    assert PREFIX in installed.parents and installed != REPO / PKG, (
        f"{PKG} was imported from the source tree ({installed}); "
        "the tests are meant to run against the pip-installed copy"
    )
    stale = []
    for src in sorted((REPO / PKG).rglob("*.py")):
        rel = src.relative_to(REPO / PKG)
        dst = installed / rel
        if not dst.is_file() or not filecmp.cmp(src, dst, shallow=False):
            stale.append(str(rel))
    assert not stale, (
        f"{stale} missing from or different in the installed copy: a stale "
        "install (run `make test`, which reinstalls) or a directory without "
        "__init__.py, which find_packages leaves out"
    )


def test_package_xml():
    root = ET.parse(PREFIX / "share" / PKG / "package.xml").getroot()
    assert root.tag == "package"
    assert root.get("format") == "3"
    assert root.findtext("name") == PKG
    assert root.findtext("version") == importlib.metadata.version(PKG)
    assert root.findtext("license") == "Apache-2.0"
    assert root.findtext("export/build_type") == "ament_python"
    assert root.find("maintainer").get("email")


def test_package_xml_is_valid_for_catkin_pkg():
    package = pytest.importorskip("catkin_pkg.package")
    parsed = package.parse_package(str(REPO / "package.xml"))
    parsed.validate()
    assert parsed.package_format == 3


def test_ros_is_not_an_install_requirement():
    from packaging.requirements import Requirement

    names = {Requirement(r).name.lower().replace("_", "-") for r in importlib.metadata.requires(PKG) or []}
    ros = {n for n in names if n.startswith("ros-") or n == "rclpy" or n.endswith("-msgs")}
    assert not ros, f"ROS belongs in requirements.txt, not install_requires: {ros}"


def test_pip_install_puts_executables_in_lib():
    for name in console_scripts():
        assert os.access(PREFIX / "bin" / name, os.X_OK)
        wrapper = PREFIX / "lib" / PKG / name
        assert wrapper.is_file(), f"{wrapper} missing"
        assert os.access(wrapper, os.X_OK), f"{wrapper} is not executable"
        text = wrapper.read_text()
        assert text.startswith("#!/bin/sh\n")
        assert f'/../../bin/{name}"' in text


@pytest.mark.skipif(importlib.util.find_spec(f"{PKG}.cli") is None, reason=f"{PKG}.cli is not written yet")
def test_lib_wrapper_runs_the_cli():
    run = subprocess.run(
        [str(PREFIX / "lib" / PKG / "reentry-estimator"), "--help"], capture_output=True, text=True, timeout=60
    )
    assert run.returncode == 0, run.stderr


def copy_source(dest):
    def ignore(directory, names):
        ignored = {n for n in names if n == "__pycache__" or n.endswith(".egg-info")}
        if Path(directory).resolve() == REPO:
            ignored |= NOT_SOURCE & set(names)
        return ignored

    shutil.copytree(REPO, dest, ignore=ignore)


def test_colcon_build(tmp_path):
    for module in ("colcon_core", "colcon_ros", "colcon_python_setup_py"):
        if importlib.util.find_spec(module) is None:
            pytest.skip(f"{module} is not importable, so colcon build is not checked")
    colcon = shutil.which("colcon", path=str(Path(sys.executable).parent))
    if colcon is None:
        pytest.skip("no colcon executable beside this interpreter")

    workspace = tmp_path / "ws"
    copy_source(workspace / "src" / PKG)
    env = dict(
        os.environ,
        COLCON_HOME=str(tmp_path / "colcon_home"),
        PATH=str(Path(sys.executable).parent) + os.pathsep + os.environ["PATH"],
    )
    run = subprocess.run(
        [
            colcon,
            "--log-base",
            "log",
            "build",
            "--base-paths",
            "src",
            "--build-base",
            "build",
            "--install-base",
            "install",
            "--event-handlers",
            "console_direct+",
        ],
        cwd=workspace,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 0, run.stdout + run.stderr
    # colcon-ros warns when it has to add the index marker or package.xml itself.
    assert "doesn't explicitly install" not in run.stdout + run.stderr

    prefix = workspace / "install" / PKG
    check_share_tree(prefix)
    for name in console_scripts():
        script = prefix / "lib" / PKG / name
        assert os.access(script, os.X_OK), f"{script} missing or not executable"
        # setuptools' entry-point script from install_scripts, not the pip-only
        # wrapper: the two must never both target this path.
        first_line = script.read_text().splitlines()[0]
        assert first_line.startswith("#!") and "python" in first_line, first_line
