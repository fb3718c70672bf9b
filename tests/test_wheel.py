"""A plain (non-editable) wheel installs nothing under a generic name: beside the index's own
``console`` package it runs ``tandem --help``, ``tandem screenshot --session`` and ``tandem demo``.

The fresh venv gets its third-party dependencies from this environment through a ``.pth`` line
(a path, not a site directory, so this environment's editable install of Tandem is not run) and
Tandem only from the wheel; ``console`` comes from the package index.
"""

from __future__ import annotations

import os
import subprocess
import sys
import sysconfig
import venv
from pathlib import Path

import pytest

from tandem.console.screenshot_cmd import CHROMIUM, free_port

REPO = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.slow


def run(args: list[str], *, cwd: Path, timeout: float = 300.0) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    return subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """bin/ of a fresh venv holding the wheel and the index's ``console``."""
    root = tmp_path_factory.mktemp("wheel")
    out = run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(root / "dist"), str(REPO)], cwd=root)
    assert out.returncode == 0, out.stderr[-2000:]
    wheel = next((root / "dist").glob("tandem_chair-*.whl"))
    venv.create(root / "venv", with_pip=True)
    site = next((root / "venv" / "lib").glob("python*/site-packages"))
    (site / "tandem_test_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    bin_dir = root / "venv" / "bin"
    out = run([str(bin_dir / "python"), "-m", "pip", "install", "-q", "--no-deps", str(wheel), "console"], cwd=root)
    assert out.returncode == 0, out.stderr[-2000:]
    return bin_dir


def test_beside_the_index_console_package_tandem_help_runs(installed: Path, tmp_path: Path) -> None:
    out = run([str(installed / "python"), "-c", "import console, tandem.console.cli as ours; "
               "print(console.__file__); print(ours.__file__)"], cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    theirs, ours = out.stdout.strip().splitlines()[-2:]
    venv_root = str(installed.parent)
    assert theirs.startswith(venv_root) and theirs.endswith("site-packages/console/__init__.py")
    assert ours.startswith(venv_root) and ours.endswith("site-packages/tandem/console/cli.py")  # the wheel's, not the checkout's
    out = run([str(installed / "tandem"), "--help"], cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert "usage: tandem" in out.stdout and "screenshot" in out.stdout


@pytest.mark.skipif(not Path(CHROMIUM).is_file(), reason=f"{CHROMIUM} missing: `make browser` installs it")
def test_from_the_wheel_a_session_its_screenshot_and_the_demo_run(installed: Path, tmp_path: Path) -> None:
    tandem = str(installed / "tandem")
    out = run([tandem, "sim", "--laps", "1", "--max-lap-time", "60", "--no-progress", "--out", "s.mcap"], cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    out = run([tandem, "screenshot", "--session", "s.mcap", "--out", "s.png"], cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    assert (tmp_path / "s.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    port = free_port()
    out = run([tandem, "demo", "--no-camera", "--duration", "3", "--port", str(port)], cwd=tmp_path, timeout=120)
    assert out.returncode == 0, (out.stdout[-2000:], out.stderr[-2000:])
    assert f"http://127.0.0.1:{port}" in out.stdout + out.stderr
