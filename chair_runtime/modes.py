"""The session's two choices, one enum each, shared by the negotiation, the runtime and the wire.

Who holds HIP₂ (``AssistSource``) and what the user's device renders (``Feedback``) are each one
concept from the haptic loop up to the study's tables: the values are the wire's and the CLI's.
Within a mode, who drives HIP₂ at this moment is ``Hip2Source`` (the state tells the console).
"""

from __future__ import annotations

from enum import Enum


class AssistSource(str, Enum):
    """Who holds HIP₂."""

    NONE = "none"  # no assistant: the HIP₂ spring is absent and the NIP follows the user alone
    HUMAN = "human"  # HHI: a second device driven by the assistant's hand, feeling −F_H2N
    LEARNED = "learned"  # HRI: the device is off; the policy's command is x_HIP2 (velocity given)


class Hip2Source(str, Enum):
    """Who drives HIP₂ at this moment (the mode says who may; this says who does)."""

    NOBODY = "nobody"  # assist none: the user drives alone
    ASSISTANT = "assistant"  # a simulated assistant's hand
    REMOTE = "remote"  # a remote assistant's device or console pad
    POLICY = "policy"  # the learned policy
    SUPERVISED = "supervised"  # the learned policy, with a person watching who may take over
    TAKEN_OVER = "taken_over"  # that person, who took HIP₂ from the policy (an intervention)

    @property
    def assist(self) -> AssistSource:
        """The mode in which this source drives HIP₂ (asked at 1 kHz: a lookup, nothing built)."""
        return _SOURCE_MODE[self]


_SOURCE_MODE = {Hip2Source.NOBODY: AssistSource.NONE, Hip2Source.ASSISTANT: AssistSource.HUMAN,
                Hip2Source.REMOTE: AssistSource.HUMAN, Hip2Source.POLICY: AssistSource.LEARNED,
                Hip2Source.SUPERVISED: AssistSource.LEARNED, Hip2Source.TAKEN_OVER: AssistSource.LEARNED}


class Feedback(str, Enum):
    """What the user's device renders (paper §5.1)."""

    HAPTIC = "haptic"  # F_d1 = −F_H1N: the user feels the partner through the NIP
    NONE = "none"  # F_d1 = −Kp_hn x_HIP1 − Kd_hn v_HIP1 (eq. 8): as if tied to the origin

    @property
    def code(self) -> str:
        """The paper's label for the condition: H or NH."""
        return "H" if self is Feedback.HAPTIC else "NH"


class LocalisationHealth(str, Enum):
    """What the localiser can honestly say of its estimate (``amcl.localisation_health``)."""

    NONE = "none"  # no localiser: the pose is the simulator's ground truth
    CONVERGED = "converged"  # one hypothesis, and the scan agrees with the map from it
    UNCERTAIN = "uncertain"  # the scan agrees, but the weight is split between hypotheses
    LOST = "lost"  # the scan disagrees with the map from the estimate, or no estimate yet
