"""What a simulated session drives: a body (limits and footprint) and the lasers on it.

The chair is the ARTA: 1.1 × 0.65 m with its three lasers. Some public maps are made for a far
smaller robot — the turtlebot3 maps wind 0.4 m from their pillars, where this chair cannot even
turn — so localisation on them is measured with the robot they were made for, a TurtleBot3
Burger and its LDS-01. Everything else stays as it is: the simulated people drive it, the
localiser and its parameters are the chair's.
"""

from __future__ import annotations

from dataclasses import dataclass

from tandem.chair_runtime.footprint import ChairParams
from tandem.chair_runtime.sim.lasers import ARTA_RIG, TURTLEBOT3_RIG, ChairLaserRig
from tandem.common.errors import InputError


@dataclass(frozen=True)
class Robot:
    """A simulated vehicle: its body and its laser rig."""

    name: str
    body: ChairParams
    lasers: ChairLaserRig
    about: str

    def session_fields(self) -> dict[str, object]:
        """The ``SessionConfig`` fields that put a session on this robot."""
        return {"chair": self.body, "lasers": self.lasers}


ROBOTS: dict[str, Robot] = {
    robot.name: robot
    for robot in (
        Robot("arta", ChairParams(), ARTA_RIG, "the ARTA chair, 1.1 × 0.65 m, two URG-04LX and an LMS-200"),
        # ROBOTIS e-manual: 138 × 178 mm, 0.22 m/s, 2.84 rad/s, wheels 160 mm apart; nav2's
        # TurtleBot3 parameters: 2.5 m/s², 3.2 rad/s². The footprint is centred on the axle here.
        Robot("turtlebot3", ChairParams(v_max=0.26, w_max=1.0, a_max=2.5, alpha_max=3.2, length=0.138,
                                        width=0.178, track=0.160),
              TURTLEBOT3_RIG, "a TurtleBot3 Burger, 0.14 × 0.18 m, one LDS-01 (360°, 3.5 m, 5 Hz)"),
    )
}


def robot(name: str) -> Robot:
    """The robot called ``name``; a one-line error listing the others otherwise."""
    try:
        return ROBOTS[name]
    except KeyError:
        raise InputError(f"robot: must be one of {', '.join(ROBOTS)}, got {name!r}") from None
