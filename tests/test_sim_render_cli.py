"""``baxter-pour sim render`` shows its progress (it used to be silent for ~40 s)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from baxter_pour.cli import main


def test_sim_render_counts_its_frames_on_stderr(tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "render"
    assert main(["sim", "render", "--out", str(out), "--fps", "2", "--width", "32",
                 "--height", "24"]) == 0
    frames = sorted(out.glob("frame_*.png"))
    assert frames
    captured = capsys.readouterr()
    assert f"wrote {len(frames)} frames" in captured.out
    # The progress display (stderr, not the command's output): frames done of expected.
    counts = [int(n) for n in re.findall(r"sim render:[^\r\n]*?(\d+)/\d+", captured.err)]
    assert counts, captured.err
    assert max(counts) == len(frames)
    assert "sim render" not in captured.out
