"""``baxter-pour sim render`` shows its progress (it used to be silent for ~40 s)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_sim_render_counts_its_frames_on_stderr(tmp_path: Path) -> None:
    """In a process of its own: MuJoCo's GL backend is chosen once per process (other
    render tests pick theirs)."""
    out = tmp_path / "render"
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [env.get("PYTHONPATH")])])
    proc = subprocess.run(
        [sys.executable, "-m", "baxter_pour", "sim", "render", "--out", str(out), "--fps", "2",
         "--width", "32", "--height", "24"],
        capture_output=True, text=True, timeout=300, env=env, check=False)
    assert proc.returncode == 0, proc.stderr
    frames = sorted(out.glob("frame_*.png"))
    assert frames
    assert f"wrote {len(frames)} frames" in proc.stdout
    # The progress display (stderr, not the command's output): frames done of expected
    # (expected: an estimate from the plan's duration; off a terminal, plain lines).
    counts = [int(n) for n in re.findall(r"sim render:[^\r\n]*?(\d+)/\d+", proc.stderr)]
    assert counts, proc.stderr
    assert 1 <= counts[-1] <= len(frames)
    assert counts == sorted(counts)
    assert "\r" not in proc.stderr
    assert "sim render" not in proc.stdout
