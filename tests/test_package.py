"""Package metadata: installable beside any recent torch, licensed, PyPI-ready."""
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

packaging = pytest.importorskip("packaging.requirements")
from packaging.requirements import Requirement  # noqa: E402
from packaging.version import Version  # noqa: E402


@pytest.fixture(scope="module")
def dist():
    """The keyword arguments setup.py passes to ``setuptools.setup`` (nothing is built)."""
    import os
    import runpy
    import types

    import setuptools

    captured = {}
    cwd, real_setup = os.getcwd(), setuptools.setup
    os.chdir(ROOT)
    setuptools.setup = lambda **kwargs: captured.update(kwargs)
    try:
        runpy.run_path(str(ROOT / "setup.py"), run_name="__main__")
    finally:
        setuptools.setup = real_setup
        os.chdir(cwd)
    return types.SimpleNamespace(**captured)


def _requirement(dist, name):
    for line in dist.install_requires:
        req = Requirement(line)
        if req.name.replace("_", "-") == name:
            return req
    raise AssertionError(f"{name} is not in install_requires")


def test_torch_has_a_floor_and_no_cap(dist):
    spec = _requirement(dist, "torch").specifier
    assert all(s.operator == ">=" for s in spec), f"torch must only have a floor (got {spec})"
    for version in ("2.13.0", "2.14.1", "2.15.0", "3.0.0"):
        assert spec.contains(Version(version)), f"torch {version} would not install ({spec})"
    assert not spec.contains(Version("1.13.1"))


def test_setup_script_pins_the_cpu_torch_first():
    script = (ROOT / "scripts" / "setup_env.sh").read_text()
    pin = script.index('"torch==2.13.0"')
    assert pin < script.index('install -q -e'), "torch must be installed before the package"


def test_license_file_and_metadata(dist):
    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("MIT License")
    assert re.search(r"Copyright \(c\) \d{4} torch_acs developers", text)
    assert dist.license == "MIT"
    assert "LICENSE" in (dist.license_files or [])


def test_classifiers_and_urls(dist):
    classifiers = dist.classifiers
    assert any(c.startswith("Programming Language :: Python :: 3.") for c in classifiers)
    assert any(c.startswith("Topic :: Scientific/Engineering") for c in classifiers)
    urls = dist.project_urls
    assert {"Source", "Issues", "Documentation"} <= set(urls)
    assert all(u.startswith("https://") for u in urls.values())


def test_long_description_links_are_absolute(dist):
    text = dist.long_description
    assert "docs/img/albo_kernels.png" in text
    targets = re.findall(r"!?\[[^\]]*\]\(([^)\s]+)\)", text)
    assert targets
    relative = [t for t in targets if not re.match(r"https?://|#", t)]
    assert not relative, f"relative links on PyPI: {relative}"
    images = re.findall(r"!\[[^\]]*\]\(([^)\s]+)\)", text)
    assert images and all(i.startswith("https://raw.githubusercontent.com/") for i in images)
    # the README itself keeps its relative links (they work on the repository page)
    assert "](docs/img/" in (ROOT / "README.md").read_text(encoding="utf-8")


def test_pretrained_weights_are_package_data(dist):
    assert dist.package_data.get("torch_acs.pretrained.weights") == ["*.pt"]
    assert {"torch_acs.pretrained", "torch_acs.pretrained.weights"} <= set(dist.packages)


def test_built_wheel_ships_the_weights_without_packaging_warnings(tmp_path):
    """A real wheel of the working tree: every committed weight file is inside it
    (what a non-editable ``pip install`` gets), and setuptools raises no warning
    about data directories missing from ``packages``."""
    pytest.importorskip("setuptools")
    if subprocess.run([sys.executable, "-m", "pip", "--version"],
                      capture_output=True).returncode != 0:
        pytest.skip("pip is not available")
    # copy only what a build reads, so stray build folders of the checkout do not count
    src, dist_dir = tmp_path / "src", tmp_path / "dist"
    shutil.copytree(ROOT / "torch_acs", src / "torch_acs",
                    ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    for name in ("setup.py", "pyproject.toml", "README.md", "LICENSE"):
        shutil.copy2(ROOT / name, src / name)
    out = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps",
                          "--no-build-isolation", "-w", str(dist_dir), str(src)],
                         capture_output=True, text=True)
    log = out.stdout + out.stderr
    assert out.returncode == 0, log
    assert "absent from the `packages` configuration" not in log, log
    wheels = list(dist_dir.glob("torch_acs-*.whl"))
    assert len(wheels) == 1, wheels
    names = set(zipfile.ZipFile(wheels[0]).namelist())
    weights = sorted((ROOT / "torch_acs" / "pretrained" / "weights").glob("*.pt"))
    assert weights, "no committed weights found"
    for path in weights:
        assert f"torch_acs/pretrained/weights/{path.name}" in names, sorted(names)[:20]
    assert "torch_acs/pretrained/model.py" in names


def test_optional_dependencies_are_not_imported_eagerly():
    """Importing every subpackage pulls in none of the optional dependencies."""
    code = (
        "import sys, importlib, pkgutil, torch_acs\n"
        "for m in pkgutil.iter_modules(torch_acs.__path__):\n"
        "    if m.ispkg: importlib.import_module('torch_acs.' + m.name)\n"
        "print(' '.join(sorted(n for n in ('potpourri3d', 'matplotlib', 'open3d', 'pymeshlab')\n"
        "               if n in sys.modules)))\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                         text=True, timeout=300, env={"OMP_NUM_THREADS": "1",
                                                      "PATH": "/usr/bin:/bin"})
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "", f"imported at import time: {out.stdout}"
