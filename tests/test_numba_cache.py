"""The numba cache folder: beside the package, or a writable folder when it cannot be."""

from __future__ import annotations

from pathlib import Path

import airwayimg._numba_cache as nc


def test_cache_stays_beside_a_writable_package(monkeypatch):
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.setattr(nc, "_writable", lambda folder: True)
    assert nc.ensure_numba_cache() is None


def test_a_read_only_install_caches_in_a_user_folder(monkeypatch, tmp_path):
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    package = Path(nc.__file__).resolve().parent / "__pycache__"
    blocked = tmp_path / "blocked"
    monkeypatch.setenv("XDG_CACHE_HOME", str(blocked))
    # neither the package's __pycache__ nor the first choice can be written
    real = nc._writable
    monkeypatch.setattr(nc, "_writable", lambda folder: folder != package
                        and blocked not in Path(folder).parents and real(folder))
    monkeypatch.setattr(nc.Path, "home", classmethod(lambda cls: tmp_path / "home"))
    got = nc.ensure_numba_cache()
    assert got is not None and Path(got).parent == tmp_path / "home" / ".cache"
    assert Path(got).is_dir() and nc.os.environ["NUMBA_CACHE_DIR"] == got


def test_a_cache_folder_set_by_the_user_is_kept(monkeypatch, tmp_path):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(nc, "_writable", lambda folder: False)
    assert nc.ensure_numba_cache() is None
    assert nc.os.environ["NUMBA_CACHE_DIR"] == str(tmp_path)


def test_writable_is_false_where_a_file_blocks_the_folder(tmp_path):
    (tmp_path / "__pycache__").write_text("not a folder")
    assert not nc._writable(tmp_path / "__pycache__")
    assert nc._writable(tmp_path / "ok")
