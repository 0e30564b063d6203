"""The launcher's bytecode refresh (smdob.nodes.bytecode): it writes what a process would
otherwise compile from source at every import, and nothing else."""

from __future__ import annotations

import importlib.util
import os
import sys

import pytest

from smdob.nodes import bytecode


@pytest.fixture
def package(tmp_path, monkeypatch):
    """A two-module package on sys.path, named as the project's packages are looked up."""
    root = tmp_path / "pkg_bytecode_probe"
    (root / "sub").mkdir(parents=True)
    (root / "__init__.py").write_text("X = 1\n")
    (root / "sub" / "__init__.py").write_text("")
    (root / "sub" / "mod.py").write_text("Y = 2\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(bytecode, "PACKAGES", ("pkg_bytecode_probe", "no_such_package_here"))
    return root


def pyc(path) -> str:
    return importlib.util.cache_from_source(str(path))


def test_refresh_writes_every_module_even_without_bytecode_writing(package, monkeypatch):
    monkeypatch.setattr(sys, "dont_write_bytecode", True)  # as PYTHONDONTWRITEBYTECODE does
    assert bytecode.package_dirs() == [str(package)]
    assert bytecode.refresh()
    for source in (package / "__init__.py", package / "sub" / "mod.py"):
        assert os.path.exists(pyc(source)), source


def test_refresh_leaves_current_files_and_rewrites_stale_ones(package):
    assert bytecode.refresh()
    mod = package / "sub" / "mod.py"
    first = os.stat(pyc(mod)).st_mtime_ns
    init_first = os.stat(pyc(package / "__init__.py")).st_mtime_ns
    mod.write_text("Y = 3  # changed\n")
    os.utime(mod, ns=(first + 10**9, first + 10**9))  # newer than its pyc, whatever the clock's grain
    assert bytecode.refresh()
    assert os.stat(pyc(mod)).st_mtime_ns != first
    assert os.stat(pyc(package / "__init__.py")).st_mtime_ns == init_first


def test_a_folder_it_cannot_write_is_reported_not_raised(package):
    (package / "__pycache__").write_text("a file where the cache folder would go")  # unwritable, even by root
    assert bytecode.refresh() is False
    assert os.path.exists(pyc(package / "sub" / "mod.py"))  # the rest is still written
