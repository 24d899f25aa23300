"""Atomic outputs: all or nothing, with ordinary permissions."""

import os
import stat

import pytest

from trialstats._atomic import atomic_dir, atomic_write_text


def _mode(path):
    return stat.S_IMODE(os.stat(path).st_mode)


def test_file_written_whole_with_umask_permissions(tmp_path):
    # the mode is taken from the umask at import, 022 on this machine and in CI
    target = tmp_path / "sub" / "out.csv"
    atomic_write_text(target, "a,b\n1,2\n")
    assert target.read_text() == "a,b\n1,2\n"
    assert _mode(target) & 0o044 == 0o044  # group and others may read, as with open()
    assert [p.name for p in target.parent.iterdir()] == ["out.csv"]


def test_dir_replaced_only_on_success(tmp_path):
    dest = tmp_path / "reports"
    with atomic_dir(dest) as work:
        (work / "a.txt").write_text("first")
    assert (dest / "a.txt").read_text() == "first"
    assert _mode(dest) & 0o055 == 0o055  # group and others may list it, as with mkdir
    with pytest.raises(RuntimeError), atomic_dir(dest) as work:
        (work / "a.txt").write_text("second")
        raise RuntimeError("boom")
    assert (dest / "a.txt").read_text() == "first"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["reports"]
