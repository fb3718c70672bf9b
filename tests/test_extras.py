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
