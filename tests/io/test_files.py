"""Atomic writes: a killed writer's temporary file is removed by the next write of the same file."""

import os
import subprocess
import sys

from lumimvs.io.files import atomic_path, write_text_atomic


def test_next_write_removes_a_killed_writers_temporary_file(tmp_path):
    target = tmp_path / "last.pt"
    # a writer that dies inside the block, as under SIGKILL: its temporary file stays behind
    code = ("import os, sys\nfrom lumimvs.io.files import atomic_path\n"
            "with atomic_path(sys.argv[1]) as t:\n    t.write_bytes(b'half')\n    os._exit(9)\n")
    assert subprocess.run([sys.executable, "-c", code, str(target)]).returncode == 9
    orphans = [p.name for p in tmp_path.iterdir()]
    assert len(orphans) == 1 and orphans[0].startswith(".last.") and orphans[0].endswith(".tmp.pt")

    with atomic_path(target) as t:  # the writer of a live process: its file must survive a sweep
        t.write_bytes(b"x")
        live = t
        with atomic_path(tmp_path / "other.pt") as t2:  # another destination: not swept, not sweeping
            t2.write_bytes(b"y")
        assert live.exists() and (tmp_path / orphans[0]).exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["last.pt", "other.pt"]
    assert target.read_bytes() == b"x"


def test_a_live_writers_temporary_file_is_kept(tmp_path):
    target = tmp_path / "a.json"
    with atomic_path(target) as t:
        t.write_text("1")
        write_text_atomic(target, "2")  # a second writer of the same file finishes first
        assert t.exists()  # our own process is alive: its temporary file is not an orphan
    assert target.read_text() == "1" and [p.name for p in tmp_path.iterdir()] == ["a.json"]


def test_temporary_names_carry_host_and_pid(tmp_path):
    with atomic_path(tmp_path / "x.npy") as t:
        assert f"-{os.getpid()}." in t.name
