"""The lockstep clock protocol, in one place: who may hold the simulator's clock, and how.

In lockstep the simulator publishes `NavState` k and advances to k + 1 only when

1. a `ThrusterCmd` answering k (`state_seq == k`) has arrived,
2. no participant holds the clock, and
3. with `wait_for_camera`, on camera steps (k % camera_decimation == 0) the frame of k has arrived.

A participant holds the clock while it works (a model thinks, a link delivery is in flight) with
`ClockHold(participant, hold=True)` and lets it run with `hold=False`; `at_step` defers a hold to
an exact later step (the think latency charged in sim time). Holds are also placed on another
participant's behalf, which is how the clock is handed over without a gap:

- the simulator starts held by `start_held_by` (time starts when the thinker takes its mission);
- the MPC holds for the thinker on the step its motion ends (`ThrusterCmd.hold_for`);
- the cerebellum holds for the link before each uplink message; the link holds for the receiver
  of each delivery (`hand_over_up` / `hand_over_down`); the gateway hands it back with its plan.

Safety: a hold older than `hold_timeout_s` (wall) is dropped, so a dead thinker cannot freeze time,
and the mission runner releases the holds of a participant whose process has exited. Every config
field that names a participant is typed `Participant` (or `OptionalParticipant`), so a typo is a
configuration error naming the key, not a simulator that stalls until the hold timeout.
"""

from __future__ import annotations

from typing import Literal, get_args

from shared.messages import ClockHold

Participant = Literal["cerebellum", "link_emu", "brain_gateway"]
OptionalParticipant = Literal["", Participant]  # "": nobody
PARTICIPANTS: tuple[Participant, ...] = get_args(Participant)

CEREBELLUM: Participant = "cerebellum"
LINK_EMU: Participant = "link_emu"
BRAIN_GATEWAY: Participant = "brain_gateway"


def hold(participant: Participant, reason: str, stamp_ns: int = 0, at_step: int = -1) -> ClockHold:
    """Stop the clock for `participant` now (or once the simulator reaches `at_step`)."""
    return ClockHold(
        stamp_ns=stamp_ns, participant=participant, hold=True, reason=reason[:256], at_step=at_step
    )


def release(participant: Participant, reason: str, stamp_ns: int = 0) -> ClockHold:
    """Let the clock run as far as `participant` is concerned (others may still hold it)."""
    return ClockHold(stamp_ns=stamp_ns, participant=participant, hold=False, reason=reason[:256])
