"""The study's design: groups, feedback orders and conditions, the experimental tracks and laps.

Both the protocol (which runs the design) and the analysis (which reads laps against it) need
these; they sit below both so neither has to import the other for them.
"""

from __future__ import annotations

GROUPS: tuple[str, ...] = ("HHI", "HRI")
ORDERS: tuple[str, ...] = ("H-NH", "NH-H")
FEEDBACK_CODE: dict[str, str] = {"haptic": "H", "none": "NH"}
FEEDBACK_OF_CODE: dict[str, str] = {code: fb for fb, code in FEEDBACK_CODE.items()}
ASSISTANT_ID = 0  # one assistant for everybody, as in the paper
EXPERIMENT_TRACKS: tuple[tuple[str, int], ...] = (("figure8", 5), ("rectangle", 3))  # the paper's Table 1
LAPS_PER_SESSION = sum(n for _, n in EXPERIMENT_TRACKS)


def experiment_tracks(session_laps: tuple[int, ...] | None = None) -> tuple[tuple[str, int], ...]:
    """(track, laps) of one experimental session: the paper's, or ``session_laps`` laps on each
    track in its order (a pilot study with fewer laps)."""
    if session_laps is None:
        return EXPERIMENT_TRACKS
    return tuple((name, int(n)) for (name, _), n in zip(EXPERIMENT_TRACKS, session_laps, strict=True))
