"""Optional extras: a missing one is a one-line error that says how to get it."""

from __future__ import annotations

import importlib.util

import pytest

from tandem.common import extras
from tandem.common.errors import InputError
from tandem.console.screenshot_cmd import take_screenshot


def hide(monkeypatch: pytest.MonkeyPatch, *names: str) -> None:
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name in names else real(name, *a))


def test_every_extra_is_declared_in_pyproject() -> None:
    import tomllib
    from pathlib import Path

    declared = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    assert set(extras.EXTRAS) <= set(declared)
    for extra, modules in extras.EXTRAS.items():
        assert len(declared[extra]) == len(modules)
    base = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())["project"]["dependencies"]
    assert not any(d.startswith(("matplotlib", "statsmodels", "pandas", "playwright")) for d in base)  # not on a chair


def test_screenshot_without_playwright_says_which_extra_and_chromium(monkeypatch: pytest.MonkeyPatch) -> None:
    hide(monkeypatch, "playwright")
    with pytest.raises(InputError) as err:
        take_screenshot("http://127.0.0.1:1/", "never.png")
    message = str(err.value)
    assert "\n" not in message
    assert "pip install 'tandem-chair[screenshot]'" in message and "apt-get install chromium" in message


def test_experiment_without_statsmodels_says_which_extra(monkeypatch: pytest.MonkeyPatch, tmp_path, capsys) -> None:
    from tandem.console.cli import main

    hide(monkeypatch, "statsmodels")
    assert main(["experiment", "--subjects", "2", "--out", str(tmp_path / "study")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("tandem experiment: error: tandem experiment needs the 'study' extra (statsmodels not")
    assert "pip install 'tandem-chair[study]'" in err and "\n" not in err
    assert not (tmp_path / "study").exists()


def test_review_without_matplotlib_says_which_extra(monkeypatch: pytest.MonkeyPatch, capsys) -> None:
    from tandem.console.cli import main

    hide(monkeypatch, "matplotlib")
    assert main(["review", "no-such.mcap", "--no-serve"]) == 2
    err = capsys.readouterr().err.strip()
    assert "needs the 'figures' extra (matplotlib not installed): pip install 'tandem-chair[figures]'" in err


def test_the_live_console_and_the_chair_import_no_matplotlib() -> None:
    """What a chair's or an assistant's computer runs: the runtime, the console, the demo."""
    import subprocess
    import sys

    code = ("import sys; import tandem.console.cli, tandem.console.demo_cmd, tandem.console.chair_cmd, "
            "tandem.webui.console_app, tandem.webui.live_sim, tandem.chair_runtime.runtime; "
            "from tandem.webui.panels import HeatmapPanel; from tandem.analysis.density import density_rgba; "
            "import numpy as np; density_rgba(np.ones((3, 3)), colormap='#d62728'); "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('matplotlib', 'statsmodels', 'pandas')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def test_a_session_screenshot_without_matplotlib_says_which_extra(monkeypatch: pytest.MonkeyPatch, capsys) -> None:
    """The review it photographs needs matplotlib: the error comes before the review is opened."""
    from tandem.console.cli import main

    hide(monkeypatch, "matplotlib")
    assert main(["screenshot", "--session", "no-such.mcap", "--out", "never.png"]) == 2
    err = capsys.readouterr().err.strip()
    assert "needs the 'screenshot' extra (matplotlib not installed): pip install 'tandem-chair[screenshot]'" in err


def test_bench_skips_a_topic_whose_extra_is_missing_and_says_so(monkeypatch: pytest.MonkeyPatch, capsys) -> None:
    from tandem.console.cli import main

    hide(monkeypatch, "matplotlib")
    assert main(["bench", "--only", "review"]) == 2  # asked for by name: an error
    assert "bench topic review needs the 'figures' extra" in capsys.readouterr().err


def test_experiment_on_a_cluster_without_dask_says_which_extra(monkeypatch: pytest.MonkeyPatch, tmp_path,
                                                               capsys) -> None:
    from tandem.console.cli import main

    hide(monkeypatch, "distributed")
    assert main(["experiment", "--subjects", "4", "--out", str(tmp_path / "study"),
                 "--scheduler", "tcp://127.0.0.1:8786"]) == 2
    err = capsys.readouterr().err.strip()
    assert "tandem experiment --scheduler needs the 'cluster' extra (distributed not installed)" in err
    assert "pip install 'tandem-chair[cluster]'" in err and "\n" not in err
    assert not (tmp_path / "study").exists()
