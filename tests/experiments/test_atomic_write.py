"""The one atomic file write (ampc._files.atomic_write) behind every result and figure file."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from ampc import _files, plots
from ampc.experiments import campaign, report, results


def test_write_creates_then_replaces_and_leaves_no_temporary(tmp_path: Path) -> None:
    target = tmp_path / "a.bin"
    assert _files.atomic_write(target, lambda h: h.write(b"one")) == target
    _files.atomic_write_text(target, "two")
    assert target.read_bytes() == b"two"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.bin"]


def test_content_is_fsynced_before_the_rename(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    events: list[str] = []
    real_fsync, real_replace = os.fsync, os.replace
    monkeypatch.setattr(_files.os, "fsync", lambda fd: (events.append("fsync"), real_fsync(fd)))
    monkeypatch.setattr(
        _files.os, "replace", lambda a, b: (events.append("replace"), real_replace(a, b))
    )
    _files.atomic_write_bytes(tmp_path / "f", b"x")
    assert events == ["fsync", "replace"]


@pytest.mark.parametrize("error", [RuntimeError("disk full"), KeyboardInterrupt()])
def test_a_failing_writer_leaves_the_old_file_and_no_temporary(
    tmp_path: Path, error: BaseException
) -> None:
    target = tmp_path / "summary.json"
    target.write_text("old")

    def half_then_fail(handle) -> None:
        handle.write(b"partial")
        raise error

    with pytest.raises(type(error)):
        _files.atomic_write(target, half_then_fail)
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["summary.json"]


def test_every_result_and_figure_writer_goes_through_the_one_helper(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    written: list[str] = []
    real = _files.atomic_write

    def spy(path, write):
        written.append(Path(path).name)
        return real(path, write)

    monkeypatch.setattr(_files, "atomic_write", spy)
    monkeypatch.setattr(results, "atomic_write", spy)
    results.atomic_write_json(tmp_path / "s.json", {"a": 1})
    results._save_npz(tmp_path / "t.npz", {"x": np.zeros(2)})
    from matplotlib.figure import Figure

    plots.save_figure(Figure(), tmp_path / "f.png")
    assert written == ["s.json", "t.npz", "f.png"]
    # The campaign and report modules write through the results helpers, not their own.
    assert campaign.atomic_write_json is results.atomic_write_json
    assert report.atomic_write_text is _files.atomic_write_text
