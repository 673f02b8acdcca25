"""The Slicer extension's layout: the module folder as Slicer loads it, and the install tree
its CMake lists make (built with a stand-in for Slicer's two build macros: layout only)."""

from __future__ import annotations

import ast
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MODULE_DIR = ROOT / "VCPPModule"


def test_module_folder_holds_only_the_module_file_and_its_lib_package():
    # Slicer loads every .py directly in a scripted module's folder as a module
    top_py = sorted(p.name for p in MODULE_DIR.glob("*.py"))
    assert top_py == ["VCPPModule.py"], top_py
    assert (MODULE_DIR / "VCPPModuleLib" / "__init__.py").exists()
    assert not any("sys.path" in line for line in (MODULE_DIR / "VCPPModule.py").read_text().splitlines()
                   if not line.lstrip().startswith("#"))


@pytest.fixture(scope="module")
def install_tree(tmp_path_factory):
    if shutil.which("cmake") is None:
        pytest.skip("cmake is not installed")
    tmp = tmp_path_factory.mktemp("ext")
    build, prefix = tmp / "build", tmp / "install"
    cfg = subprocess.run(["cmake", "-S", str(ROOT / "Testing" / "cmake_standin"), "-B", str(build),
                          f"-DVCPP_SOURCE_DIR={ROOT}"], capture_output=True, text=True)
    assert cfg.returncode == 0, cfg.stdout + cfg.stderr
    inst = subprocess.run(["cmake", "--install", str(build), "--prefix", str(prefix)], capture_output=True, text=True)
    assert inst.returncode == 0, inst.stdout + inst.stderr
    return prefix / "lib" / "Slicer-5.8" / "qt-scripted-modules"


def test_install_tree_has_every_logic_module_and_no_helper_at_the_top(install_tree):
    source = {p.relative_to(ROOT / "Logic").as_posix() for p in (ROOT / "Logic" / "vcpp").rglob("*.py")}
    installed = {p.relative_to(install_tree).as_posix() for p in (install_tree / "vcpp").rglob("*.py")}
    assert source and installed == source, (source - installed, installed - source)
    assert sorted(p.name for p in install_tree.glob("*.py")) == ["VCPPModule.py"]
    lib = {p.name for p in (install_tree / "VCPPModuleLib").glob("*.py")}
    assert lib == {p.name for p in (MODULE_DIR / "VCPPModuleLib").glob("*.py")}


def test_every_resource_the_module_opens_is_installed(install_tree):
    src = (MODULE_DIR / "VCPPModule.py").read_text()
    opened = set(re.findall(r'resourcePath\("([^"]+)"\)', src))
    assert "UI/VCPPModule.ui" in opened
    for rel in opened | {"Icons/VCPPModule.png"}:  # the icon Slicer finds by the module's name
        assert (install_tree / "Resources" / rel).is_file(), rel
        assert (MODULE_DIR / "Resources" / rel).is_file(), rel  # and beside the module in the source tree
    # the shipped phantoms the self-test and the demo open, found by the package in the install tree
    code = ("import sys; sys.path.insert(0, sys.argv[1]); from vcpp.volume.phantoms import shipped_phantoms_dir; "
            "print(shipped_phantoms_dir())")
    r = subprocess.run([sys.executable, "-I", "-c", code, str(install_tree)], capture_output=True, text=True,
                       cwd=install_tree)
    assert r.returncode == 0, r.stderr
    found = Path(r.stdout.strip())
    assert found == install_tree / "Resources" / "Phantoms"
    assert sorted(p.name for p in found.glob("*.seg.nrrd")) == [f"case{n}.seg.nrrd" for n in range(1, 8)]
    assert (install_tree / "Resources" / "Scripts" / "vcpp_batch.py").is_file()


def test_installed_module_sources_parse_and_name_only_installed_lib_modules(install_tree):
    src = (install_tree / "VCPPModule.py").read_text()
    tree = ast.parse(src, feature_version=(3, 9))
    lib = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module and n.module.startswith("VCPPModuleLib")}
    names = {a.name for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module == "VCPPModuleLib" for a in n.names}
    assert lib == {"VCPPModuleLib"} and names == {"mrml", "robot_view"}
    assert all((install_tree / "VCPPModuleLib" / f"{n}.py").is_file() for n in names)


def test_the_module_installs_what_the_package_needs_and_no_vtk():
    """What the module offers to pip-install in Slicer's Python is the package's base dependencies but
    numpy (Slicer ships it), and never VTK (Slicer has its own)."""
    import re
    import tomllib

    src = (MODULE_DIR / "VCPPModule.py").read_text()
    tree = ast.parse(src)
    deps = next(ast.literal_eval(n.value) for n in ast.walk(tree) if isinstance(n, ast.Assign)
                and any(isinstance(t, ast.Name) and t.id == "PYTHON_DEPENDENCIES" for t in n.targets))
    meta = tomllib.loads((MODULE_DIR.parent / "pyproject.toml").read_text())["project"]
    base = {re.split(r"[<>=\[ ;]", d, 1)[0].lower() for d in meta["dependencies"]}
    assert set(v.lower() for v in deps.values()) == base - {"numpy"}
    assert not any("vtk" in v.lower() for v in deps.values())
