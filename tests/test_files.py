"""The one atomic writer (mass_net.files): permissions of an ordinary write, all-or-nothing replacement."""

import os

import pytest

from mass_net.files import atomic_target, write_atomic


def _ordinary_mode(tmp_path):
    with open(tmp_path / "ordinary", "w") as f:
        f.write("x")
    return os.stat(tmp_path / "ordinary").st_mode & 0o777


def test_write_atomic_gives_an_ordinary_files_permissions_and_replaces_the_whole_file(tmp_path):
    target = tmp_path / "sub" / "result.json"
    write_atomic(target, "old")
    write_atomic(target, b"new contents")
    assert target.read_bytes() == b"new contents"
    assert os.stat(target).st_mode & 0o777 == _ordinary_mode(tmp_path)  # not mkstemp's 0600
    assert sorted(p.name for p in target.parent.iterdir()) == ["result.json"]  # no temporary left


def test_a_failed_write_leaves_the_target_as_it_was(tmp_path):
    target = tmp_path / "plot.png"
    write_atomic(target, "before")
    with pytest.raises(RuntimeError), atomic_target(target) as tmp:
        tmp.write_bytes(b"half a figure")
        raise RuntimeError("the writer failed")
    assert target.read_text() == "before"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plot.png"]


def test_atomic_target_keeps_the_suffix_for_writers_that_choose_a_format_by_it(tmp_path):
    target = tmp_path / "trace.npz"
    with atomic_target(target) as tmp:
        assert tmp.suffix == ".npz" and tmp.parent == target.parent and not tmp.exists()
        tmp.write_bytes(b"data")
    assert target.read_bytes() == b"data"
    assert os.stat(target).st_mode & 0o777 == _ordinary_mode(tmp_path)
