"""fswemu design launch: bad input refused before the design flies (exit 2); --verify without --out writes nothing."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


def design(*args: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "tools.cli", "design", "launch", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--out", "/proc/nosuch/m.toml"], "--out /proc/nosuch/m.toml: no such directory /proc/nosuch"),
        (["--out", "/tmp"], "--out /tmp: is a directory"),
        (["--scenario", "/nonexistent/launch.toml", "--out", "/tmp/never.toml"], "scenario file not found"),
        (["--scenario", "scenarios/lateral.toml", "--out", "/tmp/never.toml"], "not launch_vehicle"),
    ],
)
def test_bad_input_is_refused_before_the_design_flies(args: list[str], message: str) -> None:
    r = design(*args, "-q", timeout=30)  # the design itself takes 10 s and more: refused before it
    assert r.returncode == 2, r.stdout + r.stderr
    assert message in r.stderr and "Traceback" not in r.stderr
    assert "wrote" not in r.stdout


def test_verify_without_out_writes_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """The documented `fswemu design launch --verify` used to overwrite the tracked mission file."""
    from tools import design_launch

    tracked = tmp_path / "vls_mission.toml"  # stands in for the tracked file (never the real one, even if broken)
    text = design_launch.DEFAULT_MISSION.read_text()
    tracked.write_text(text)
    monkeypatch.setattr(design_launch, "DEFAULT_MISSION", tracked)
    monkeypatch.setattr(design_launch, "REPO", tmp_path)
    assert design_launch.main_design_launch(None, None, verify=True, quiet=True) == 0
    assert tracked.read_text() == text
    out = capsys.readouterr().out
    assert "not written (--verify without --out)" in out and "wrote" not in out
    assert "nominal pa+psg" in out  # and it verified the new design
