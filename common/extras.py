"""Optional extras: a one-line error that says how to install one, instead of a traceback.

A chair computer, or an assistant's, installs ``tandem-chair`` alone: the runtime, the live
console, the simulator, training. The extras are for research: ``[figures]`` (matplotlib: the
review's colour bars and trajectories, map and density pictures), ``[study]`` (the study's
statistics and figures: statsmodels, pandas, matplotlib) and ``[screenshot]`` (playwright with
Debian's chromium, and matplotlib for the review it photographs), each checked where a command
first needs it.
"""

from __future__ import annotations

import importlib.util

from tandem.common.errors import InputError

#: extra → the modules it provides
EXTRAS: dict[str, tuple[str, ...]] = {
    "figures": ("matplotlib",),
    "study": ("statsmodels", "pandas", "matplotlib"),
    "screenshot": ("playwright", "matplotlib"),
}


def require(extra: str, *, purpose: str, hint: str = "") -> None:
    """Raise a one-line InputError naming the extra and how to get it when any of its modules is missing."""
    missing = [m for m in EXTRAS[extra] if importlib.util.find_spec(m) is None]
    if missing:
        raise InputError(f"{purpose} needs the '{extra}' extra ({', '.join(missing)} not installed): "
                         f"pip install 'tandem-chair[{extra}]'{hint}")
