"""The derived-data cache (cgdb_mj.cache): keys that tell inputs apart, entries read back as
stored and read-only, and a root that follows the environment."""

from __future__ import annotations

import numpy as np

from cgdb_mj import cache


def test_content_keys_tell_apart_same_bytes_of_another_dtype_or_shape_and_parts_split_otherwise():
    """A key covers each array's dtype, shape and bytes, and the boundaries between parts
    (`content_key`): two inputs whose bytes agree but mean other meshes must not share an entry."""
    zeros = np.zeros(6, np.float32)
    assert cache.content_key(zeros) != cache.content_key(zeros.view(np.int32))  # the same 24 bytes
    assert cache.content_key(zeros.reshape(2, 3)) != cache.content_key(zeros.reshape(3, 2))
    assert cache.content_key(1, 23) != cache.content_key(12, 3)  # "123" either way without a boundary
    # What decides a key is the values: a transposed view keys as its contiguous copy, a copy as the original.
    a = np.arange(6.0).reshape(2, 3)
    assert cache.content_key(a.T, 0.5) == cache.content_key(np.ascontiguousarray(a.T), 0.5)
    assert cache.content_key(a, "coacd") == cache.content_key(a.copy(), "coacd") != cache.content_key(a, "coacd2")


def test_an_entry_reads_back_as_stored_read_only_and_the_root_follows_the_environment(tmp_path, monkeypatch):
    monkeypatch.setenv("CGDB_MJ_CACHE", str(tmp_path / "c"))
    parts = {"vertices": np.arange(12.0).reshape(4, 3), "faces": np.array([[0, 1, 2], [0, 2, 3]], np.int32)}
    cache.store_arrays("coacd", "k", parts)
    got = cache.load_arrays("coacd", "k")
    assert got.keys() == parts.keys()
    for k, a in parts.items():
        np.testing.assert_array_equal(got[k], a)
        assert got[k].dtype == a.dtype
        assert not got[k].flags.writeable  # a caller cannot change what the next read gets
    assert [p.name for p in (tmp_path / "c" / "coacd").iterdir()] == ["k.npz"]  # no temporary file left
    assert cache.load_arrays("coacd", "absent") is None
    # Unset or empty: $XDG_CACHE_HOME/cgdb_mj, else ~/.cache/cgdb_mj (cache_dir's docstring).
    monkeypatch.setenv("CGDB_MJ_CACHE", "")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache.cache_dir() == tmp_path / "xdg" / "cgdb_mj"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert cache.cache_dir() == tmp_path / "home" / ".cache" / "cgdb_mj"
