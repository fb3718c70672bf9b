"""Another assistant, another user or another NIP for one simulated session, by dotted key.

A sensitivity sweep (``tandem experiment --sweep``) asks what the study would say if the
assistant had no reaction delay, or the NIP were better damped. The simulated people are the
test, not the lever: their defaults and their draws (``UserParams.draw``,
``AssistantParams.draw``) stay as they are, and a session is *given* overrides instead, each a
dotted key and a number:

- ``user.FIELD`` — every field of :class:`UserParams` (the same value for every subject: it
  replaces that field of each drawn person, the rest of the person stays theirs);
- ``assistant.FIELD`` — every field of :class:`AssistantParams`, and ``assistant.rest_grip``:
  her grip while not intervening (``control.ASSISTANT_REST_GRIP``, 0.15: a resting hand; 1 a
  firm one), firming to a full grip as she engages as :func:`control.assistant_grip` does;
- ``negotiation.FIELD`` — the NIP's dynamics in :class:`NegotiationParams` (gains, mass, force
  clamp; not its dt or deadband, which the simulated session takes from elsewhere).

Each key and value is checked here, once, against the same ranges the dataclasses enforce, so a
bad sweep fails before anything runs.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, fields, replace

from tandem.chair_runtime.control import AssistantIntent, Hip2Plan
from tandem.chair_runtime.modes import Hip2Source
from tandem.chair_runtime.negotiation import NegotiationParams
from tandem.chair_runtime.sim.people import AssistantParams, UserParams
from tandem.common.errors import InputError

REST_GRIP = "assistant.rest_grip"
NEGOTIATION_FIELDS: tuple[str, ...] = ("kp_hn", "kd_hn", "kp_no", "kd_no", "mass", "force_limit")
_SECTIONS: dict[str, type] = {"user": UserParams, "assistant": AssistantParams, "negotiation": NegotiationParams}


def valid_keys() -> tuple[str, ...]:
    """Every key a session can be given, in the order ``--help`` lists them."""
    people = [f"{section}.{f.name}" for section in ("user", "assistant") for f in fields(_SECTIONS[section])]
    return (*people, REST_GRIP, *(f"negotiation.{name}" for name in NEGOTIATION_FIELDS))


def _number(key: str, raw: object) -> float:
    if isinstance(raw, bool):
        raise InputError(f"{key}: expected a number, got {raw!r}")
    try:
        value = float(raw)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise InputError(f"{key}: expected a number, got {raw!r}") from None
    if not math.isfinite(value):
        raise InputError(f"{key}: must be finite, got {raw!r}")
    return value


@dataclass(frozen=True)
class Overrides:
    """Checked ``(key, value)`` pairs, sorted by key; empty: the session as it always was."""

    values: tuple[tuple[str, float], ...] = ()

    @classmethod
    def of(cls, pairs: Mapping[str, object] | Iterable[tuple[str, object]]) -> Overrides:
        """Check every key (one of :func:`valid_keys`) and value (a number in the field's range):
        a one-line InputError naming the key otherwise."""
        items = list(pairs.items() if isinstance(pairs, Mapping) else pairs)
        keys = valid_keys()
        checked: dict[str, float] = {}
        for key, raw in items:
            if key not in keys:
                raise InputError(f"{key}: not a parameter a session can be given; valid keys: {', '.join(keys)}")
            if key in checked:
                raise InputError(f"{key}: given twice")
            checked[key] = _checked(key, _number(key, raw))
        return cls(tuple(sorted(checked.items())))

    def __bool__(self) -> bool:
        return bool(self.values)

    def get(self, key: str) -> float | None:
        return dict(self.values).get(key)

    def section(self, name: str) -> dict[str, float]:
        """``{field: value}`` of one section's keys (``assistant.rest_grip`` is not a field)."""
        prefix = f"{name}."
        return {k.removeprefix(prefix): v for k, v in self.values if k.startswith(prefix) and k != REST_GRIP}

    def user(self, params: UserParams) -> UserParams:
        """A drawn user with the overridden fields replaced (the others stay the person's)."""
        changed = self.section("user")
        return replace(params, **changed) if changed else params

    def assistant(self, params: AssistantParams) -> AssistantParams:
        changed = self.section("assistant")
        return replace(params, **changed) if changed else params

    def negotiation(self) -> NegotiationParams | None:
        """The NIP's parameters, or None for the paper's (the default everywhere)."""
        changed = self.section("negotiation")
        return NegotiationParams(**changed) if changed else None

    def grip(self, plan: Hip2Plan, assistant: AssistantIntent | None) -> float:
        """The simulated assistant's grip this tick: with ``assistant.rest_grip`` her resting hand
        is that firm, firming to a full grip as she engages (as ``control.assistant_grip`` does
        from its constant); every other grip — a remote person's, the policy's — as planned."""
        rest = self.get(REST_GRIP)
        if rest is None or assistant is None or not (plan.source is Hip2Source.ASSISTANT or plan.hand):
            return plan.grip
        return rest + (1.0 - rest) * float(assistant.engagement)

    def as_dict(self) -> dict[str, float]:
        return dict(self.values)


def _checked(key: str, value: float) -> float:
    """``value`` if its field takes it, by the dataclass's own range check (on its defaults)."""
    section, _, name = key.partition(".")
    if key == REST_GRIP:
        if not 0.0 <= value <= 1.0:
            raise InputError(f"{key}: must lie in [0, 1] (0.15: a resting hand, 1: a firm one), got {value:g}")
        return value
    try:
        if section == "negotiation":
            NegotiationParams(**{name: value})
        else:
            replace(_SECTIONS[section](), **{name: value})
    except InputError as exc:  # "UserParams.reaction_delay: must lie in …" → the key the user typed
        raise InputError(f"{key}: {str(exc).partition(': ')[2]}") from None
    return value
