"""Running the command-line tools as a user does, and the one-line error every bad input gives."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable


def run(*args, module: str | None = "sitl", script: Path | None = None, timeout: float = 180.0):
    """``python -m MODULE ARGS`` (or ``python SCRIPT ARGS``) from the repository, output captured."""
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    cmd = [PY, str(script)] if script is not None else [PY, "-m", module]
    return subprocess.run(cmd + [str(a) for a in args], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=timeout)


def one_line(out, *parts) -> str:
    """The process exited 2 with one stderr line (no traceback) holding every part."""
    lines = out.stderr.strip().splitlines()
    assert out.returncode == 2, (out.returncode, out.stderr)
    assert len(lines) == 1 and "Traceback" not in out.stderr, out.stderr
    for part in parts:
        assert part in lines[0], lines[0]
    return lines[0]
