"""Safety rules of the live chair: stale inputs, E-stop latch, one assistant at a time.

Pure logic with time passed in (no clocks inside), so every rule is tested with simulated
times and the same code runs in the simulator and on the chair:

- the assistant's input older than ``assistant_timeout_s`` (150 ms) → the assistant's HIP is
  released (the NIP then follows the user alone, as when the assistant lets go of the device);
- the user's input older than ``user_timeout_s`` (80 ms) → the chair stops;
- an E-stop latches until an explicit reset;
- only the assistant who took over explicitly drives HIP2; anyone else's inputs are rejected
  and counted;
- while an assistant is in control, another may take over only by forcing it (an explicit
  override the runtime logs), and only the controller may change what the chair does (mode,
  recording, training, initial pose, E-stop reset); anyone may engage the E-stop.

Senders are identities the transport vouches for (the key a message came on), never a body field.
"""

from __future__ import annotations

import enum
import math
from collections import Counter, OrderedDict
from collections.abc import Hashable, Iterable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

from tandem.common.errors import InputError


class Watchdog:
    """Input freshness: stale when nothing was fed for longer than ``timeout_s``.

    Never fed counts as stale: a chair must not move on an input it has not seen yet. Feeding an
    older time than the newest one keeps the newest (late packets do not rejuvenate it).
    """

    def __init__(self, timeout_s: float) -> None:
        if not (math.isfinite(timeout_s) and timeout_s > 0.0):
            raise InputError(f"watchdog: timeout_s must be finite and > 0, got {timeout_s}")
        self.timeout_s = float(timeout_s)
        self._last: float | None = None

    def feed(self, t: float) -> None:
        if self._last is None or t > self._last:
            self._last = float(t)

    def reset(self) -> None:
        """Forget the last feed: stale until fed again."""
        self._last = None

    def age(self, t: float) -> float:
        """Seconds since the last feed (inf when never fed)."""
        return math.inf if self._last is None else t - self._last

    def stale(self, t: float) -> bool:
        return self.age(t) > self.timeout_s


class SequenceGuard:
    """Input order per (stream, sender, session): a sample whose ``seq`` is not above the last one
    accepted from the same session is a replay or a reorder.

    Why per session: a restarted publisher (a new random session id) counts from 0 again and must
    not be locked out by its own earlier numbers, and a wild ``seq`` from one session cannot block
    another. At most ``sessions_per_sender`` sessions are remembered per (stream, sender), the
    least recently used forgotten first, so a stream of fresh session ids cannot grow memory."""

    def __init__(self, sessions_per_sender: int = 8) -> None:
        if sessions_per_sender < 1:
            raise InputError(f"sequence guard: sessions_per_sender must be >= 1, got {sessions_per_sender}")
        self._limit = sessions_per_sender
        self._last: dict[tuple[Hashable, str], OrderedDict[int, int]] = {}

    def accept(self, stream: Hashable, sender: str, session: int, seq: int) -> bool:
        sessions = self._last.setdefault((stream, sender), OrderedDict())
        last = sessions.get(session)
        if last is not None and seq <= last:
            return False
        sessions[session] = seq
        sessions.move_to_end(session)
        if len(sessions) > self._limit:
            sessions.popitem(last=False)
        return True


@dataclass(frozen=True)
class SafetyDecision:
    """What the control tick must do now, and why.

    ``chair_stopped`` overrides everything (command zero); ``assistant_released`` removes HIP2
    from the negotiation. ``reason`` is empty when nothing is restricted.
    """

    assistant_released: bool
    chair_stopped: bool
    estop: bool
    controller: str | None
    reason: str
    counters: Mapping[str, int] = field(default_factory=dict)


class TakeOver(enum.Enum):
    """How a take-over went; true unless refused."""

    TAKEN = "taken"
    FORCED = "forced"  # from another assistant in control: the override the runtime logs
    REFUSED = "refused"

    def __bool__(self) -> bool:
        return self is not TakeOver.REFUSED


class SafetySupervisor:
    """The chair's safety state machine. Feed it every input with its arrival time; ask
    ``decide(t)`` once per control tick.

    ``yielding``: controllers anyone may take over from without forcing (the simulated assistant,
    which holds HIP2 only until a person asks for it)."""

    def __init__(self, *, assistant_timeout_s: float = 0.15, user_timeout_s: float = 0.08,
                 yielding: Iterable[str] = ()) -> None:
        self._assistant = Watchdog(assistant_timeout_s)
        self._user = Watchdog(user_timeout_s)
        self._yielding = frozenset(yielding)
        self._controller: str | None = None
        self._order = SequenceGuard()
        self._estop_reason: str | None = None
        self._was_stale = {"assistant": True, "user": True}
        self.counters: Counter[str] = Counter()

    # -- who drives HIP2 ----------------------------------------------------------------------
    @property
    def controller(self) -> str | None:
        return self._controller

    def _held_by_other(self, sender: str) -> bool:
        holder = self._controller
        return holder is not None and holder != sender and holder not in self._yielding

    def take_over(self, sender: str, t: float, *, force: bool = False) -> TakeOver:
        """Make ``sender`` the one assistant in control; the previous controller's later inputs
        are rejected. While another assistant holds control (even released by its watchdog: it
        may be back in a moment) only ``force`` takes it, counted in ``takeovers_forced``;
        without it the take-over is refused and counted in ``takeovers_refused``. The new
        controller's watchdog starts stale: HIP2 stays released until its first input arrives."""
        if not sender:
            raise InputError("take-over: sender id must be non-empty")
        outcome = TakeOver.TAKEN
        if self._held_by_other(sender):
            if not force:
                self.counters["takeovers_refused"] += 1
                return TakeOver.REFUSED
            self.counters["takeovers_forced"] += 1
            outcome = TakeOver.FORCED
        if sender != self._controller:
            self._controller = sender
            self._assistant.reset()
            self._was_stale["assistant"] = True
            self.counters["takeovers"] += 1
        return outcome

    def refusal(self, sender: str, what: str) -> str:
        """Why ``sender`` may not ``what`` now ("" when it may): while an assistant is in control,
        only it changes what the chair does. Refusals are counted in ``commands_refused``."""
        if not self._held_by_other(sender):
            return ""
        self.counters["commands_refused"] += 1
        return f"{self._controller} is in control: only {self._controller} may {what}"

    def release(self, sender: str) -> bool:
        """The controller hands back control; returns False when ``sender`` was not in control."""
        if sender != self._controller:
            return False
        self._controller = None
        self._assistant.reset()
        return True

    # -- inputs ---------------------------------------------------------------------------------
    def _in_order(self, stream: str, sender: str, session: int, seq: int) -> bool:
        if self._order.accept(stream, sender, session, seq):
            return True
        self.counters[f"{stream}_out_of_order"] += 1
        return False

    def accept_assistant(self, sender: str, seq: int, t: float, *, session: int = 0) -> bool:
        """An assistant device sample from ``sender``'s ``session`` arrived at ``t``: True when it
        may drive HIP2 (the controller's, in order within its session)."""
        if sender != self._controller:
            self.counters["assistant_rejected"] += 1
            return False
        if not self._in_order("assistant", sender, session, seq):
            return False
        self._assistant.feed(t)
        self.counters["assistant_accepted"] += 1
        return True

    def accept_user(self, sender: str, seq: int, t: float, *, session: int = 0) -> bool:
        """A user device sample arrived at ``t`` (a wired device feeds it every tick)."""
        if not self._in_order("user", sender, session, seq):
            return False
        self._user.feed(t)
        self.counters["user_accepted"] += 1
        return True

    def fresh_for(self, t: float) -> tuple[float, float]:
        """(user, assistant): seconds each input stays fresh after ``t`` (≤ 0: stale; −inf: never
        fed, or no assistant in control) — handed to the 1 kHz loop, which then stops and
        releases on time by itself even when the caller stalls."""
        assistant = -math.inf if self._controller is None else self._assistant.timeout_s - self._assistant.age(t)
        return self._user.timeout_s - self._user.age(t), assistant

    # -- E-stop ---------------------------------------------------------------------------------
    def estop(self, sender: str, reason: str = "") -> None:
        """Latch the E-stop. Repeated presses keep the first reason."""
        if self._estop_reason is None:
            self._estop_reason = f"e-stop by {sender}" + (f": {reason}" if reason else "")
        self.counters["estops"] += 1

    def reset_estop(self, sender: str) -> bool:
        """The explicit reset: the only way out of an E-stop, and only the controller's while an
        assistant is in control (anyone may stop the chair; not anyone may start it again)."""
        if self._estop_reason is None:
            return True
        if self.refusal(sender, "reset the E-stop"):
            self.counters["estop_resets_refused"] += 1
            return False
        self._estop_reason = None
        self.counters["estop_resets"] += 1
        return True

    @property
    def estopped(self) -> bool:
        return self._estop_reason is not None

    # -- the decision ---------------------------------------------------------------------------
    def _stale(self, name: str, dog: Watchdog, t: float) -> bool:
        stale = dog.stale(t)
        if stale and not self._was_stale[name]:
            self.counters[f"{name}_timeouts"] += 1
        self._was_stale[name] = stale
        return stale

    def decide(self, t: float) -> SafetyDecision:
        user_stale = self._stale("user", self._user, t)
        assistant_stale = self._stale("assistant", self._assistant, t)
        reasons = []
        if self._estop_reason is not None:
            reasons.append(self._estop_reason)
        if user_stale:
            reasons.append(_stale_reason("user", self._user, t))
        if self._controller is None:
            reasons.append("no assistant in control")
        elif assistant_stale:
            reasons.append(_stale_reason(f"assistant {self._controller}", self._assistant, t))
        return SafetyDecision(
            assistant_released=self._controller is None or assistant_stale,
            chair_stopped=self._estop_reason is not None or user_stale,
            estop=self._estop_reason is not None,
            controller=self._controller,
            reason="; ".join(reasons),
            counters=MappingProxyType(dict(self.counters)),
        )


def _stale_reason(who: str, dog: Watchdog, t: float) -> str:
    age = dog.age(t)
    if math.isinf(age):
        return f"no {who} input yet"
    return f"{who} input stale ({age * 1e3:.0f} ms > {dog.timeout_s * 1e3:.0f} ms)"
