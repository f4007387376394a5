"""The project's numba caches are dropped when any of its sources changes (numba checks only the
defining file, and the kernels compile in functions and constants from other modules)."""

import os

from f16_env import _numba_cache


def test_refresh_removes_the_caches_when_a_source_changes(tmp_path):
    for package in _numba_cache.PACKAGES:
        (tmp_path / package / "__pycache__").mkdir(parents=True)
        (tmp_path / package / "mod.py").write_text("x = 1\n")
    cached = tmp_path / "estimators" / "__pycache__" / "mod.f-1.py311.nbi"
    cached.write_text("index")
    other = tmp_path / "estimators" / "__pycache__" / "mod.cpython-311.pyc"
    other.write_text("bytecode")
    assert _numba_cache.refresh(tmp_path) and not cached.exists() and other.exists()
    cached.write_text("index")
    assert not _numba_cache.refresh(tmp_path) and cached.exists()  # nothing changed: kept
    source = tmp_path / "f16_env" / "mod.py"  # another package's source changes
    source.write_text("x = 2  # edited\n")
    os.utime(source, ns=(1, 1))
    assert _numba_cache.refresh(tmp_path) and not cached.exists()


def test_refresh_leaves_a_read_only_tree_alone(tmp_path):
    assert _numba_cache.refresh(tmp_path / "missing") is False  # no tree: nothing written, no error
    for package in _numba_cache.PACKAGES:
        (tmp_path / package).mkdir()
    (tmp_path / "f16_env" / "__pycache__").write_text("not a directory")  # the stamp cannot be written
    assert _numba_cache.refresh(tmp_path) is False
