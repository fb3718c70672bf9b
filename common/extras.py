"""Optional extras: a one-line error that says how to install one, instead of a traceback.

A chair computer, or an assistant's, installs ``tandem-chair`` alone: the runtime, the live
console, the simulator, training. The extras are for research: ``[figures]`` (matplotlib: the
review's colour bars and trajectories, map and density pictures), ``[study]`` (the study's
statistics and figures: statsmodels, pandas, matplotlib), ``[screenshot]`` (playwright with
Debian's chromium, and matplotlib for the review it photographs) and ``[cluster]`` (Dask
distributed, for ``tandem experiment --scheduler``), each checked where a command first needs it.
"""

from __future__ import annotations

import importlib.util

from tandem.common.errors import InputError

#: extra → the modules it provides
EXTRAS: dict[str, tuple[str, ...]] = {
    "figures": ("matplotlib",),
    "study": ("statsmodels", "pandas", "matplotlib"),
    "screenshot": ("playwright", "matplotlib"),
    "cluster": ("distributed",),
}


def missing(extra: str) -> list[str]:
    """The modules of ``extra`` that are not installed."""
    return [m for m in EXTRAS[extra] if importlib.util.find_spec(m) is None]


def needs(extra: str, *, purpose: str, hint: str = "") -> str:
    """The one-line message: what needs which extra, and how to get it."""
    return (f"{purpose} needs the '{extra}' extra ({', '.join(missing(extra))} not installed): "
            f"pip install 'tandem-chair[{extra}]'{hint}")


def require(extra: str, *, purpose: str, hint: str = "") -> None:
    """Raise a one-line InputError naming the extra and how to get it when any of its modules is missing."""
    if missing(extra):
        raise InputError(needs(extra, purpose=purpose, hint=hint))
