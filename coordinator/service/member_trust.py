"""Who the joined coordinators are, and how far the first coordinator trusts each
(docs/design.md §7.2).

:class:`Members` is the first coordinator's register of members, driven by the service loop's
thread like the run queue:

- **Identity.** A process joins by asking; the first coordinator answers with the member's id
  (the label it asked for, or that plus random characters if taken) and a random 128-bit
  secret. Every lease
  request and report must carry both. The id is public (the member's liveliness token shows
  it), the secret is not, so no other peer can lease or report as a member, and no peer can
  speak for the first coordinator's own runs: they are leased under
  :data:`~bfc.coordinator.service.run_leases.FIRST_COORDINATOR`, a name no member is ever given.
- **Liveliness.** A member counts as present from its join until its liveliness token goes.
  A token of an id that was never given (or of a member already gone) changes nothing.
- **Quarantine.** A member whose report breaks a rule (run_rows_checks.py) or whose work does
  not verify (span_checks.py) is refused from then on, for the life of this process.
- **Events.** What a member may add to the events table is bounded per minute, and so is
  what all of them together may add (a join makes a member, so a bound per member alone
  bounds nothing).
"""

from __future__ import annotations

import secrets
import time
from dataclasses import dataclass, field

from bfc.common import run_protocol as rp
from bfc.coordinator.service.run_leases import FIRST_COORDINATOR

#: members joined but never seen alive are forgotten after this (seconds)
JOIN_TIMEOUT = 120.0
#: the most members known at once (joined, alive or quarantined)
MAX_MEMBERS = 4096
#: events a member may add to the events table per minute; the rest are counted, not stored
EVENTS_PER_MINUTE = 120
#: events all members together may add per minute
ALL_EVENTS_PER_MINUTE = 600


@dataclass
class Member:
    member_id: str
    secret: str
    joined_at: float
    alive: bool = False
    gone: bool = False
    quarantined: str | None = None  #: why, once quarantined
    spans_closed: int = 0  #: spans closed so far, checked or not (probation counts these)
    rate: float = 0.0  #: generations/s, from its reports
    _minute: int = -1
    _events_this_minute: int = 0
    #: run id -> the step of the first span of this member on it that was not verified
    unverified: dict[int, int] = field(default_factory=dict)

    def may_add_event(self, now: float) -> bool:
        minute = int(now // 60)
        if minute != self._minute:
            self._minute, self._events_this_minute = minute, 0
        self._events_this_minute += 1
        return self._events_this_minute <= EVENTS_PER_MINUTE


class Members:
    def __init__(self, clock=time.monotonic) -> None:
        self._members: dict[str, Member] = {}
        #: ids whose token lives but that have not joined this process (yet): a process
        #: that joined an earlier first coordinator, which joins again (bounded)
        self._tokens_before_join: set[str] = set()
        self._clock = clock
        self._minute = -1
        self._events_this_minute = 0

    def may_add_event(self, member: Member, now: float) -> bool:
        """Whether ``member`` may add one more event now: under its own bound per minute and
        under all members' together."""
        minute = int(now // 60)
        if minute != self._minute:
            self._minute, self._events_this_minute = minute, 0
        if self._events_this_minute >= ALL_EVENTS_PER_MINUTE or not member.may_add_event(now):
            return False
        self._events_this_minute += 1
        return True

    def join(self, label: str) -> Member:
        """A new member (rp.decode_join checked ``label``), named ``label`` itself if no one
        has that name (a process that joined an earlier first coordinator keeps its id), else
        ``label`` plus random characters. No member is ever named like FIRST_COORDINATOR."""
        self._forget_stale()
        if len(self._members) >= MAX_MEMBERS:
            raise OverflowError(f"{MAX_MEMBERS} members are known already")
        base = f"m-{label}"[:64] if label.startswith(FIRST_COORDINATOR) else label
        member_id = base
        while member_id in self._members:
            member_id = f"{base[:40]}-{secrets.token_hex(4)}"
        member = Member(member_id, secrets.token_hex(rp.SECRET_LENGTH // 2), self._clock())
        member.alive = member_id in self._tokens_before_join
        self._tokens_before_join.discard(member_id)
        self._members[member_id] = member
        return member

    def get(self, member_id: str, secret: str) -> Member | None:
        """The member, if the secret is its own (constant-time compare); else None."""
        member = self._members.get(member_id)
        if member is None or not secrets.compare_digest(member.secret, secret):
            return None
        return member

    def named(self, member_id: str) -> Member | None:
        return self._members.get(member_id)

    def token_appeared(self, member_id: str) -> Member | None:
        """A liveliness token came: the member, if it is one this process named."""
        member = self._members.get(member_id)
        if member is None:
            if len(self._tokens_before_join) < MAX_MEMBERS:
                self._tokens_before_join.add(member_id)
            return None
        if member.gone:
            return None
        member.alive = True
        return member

    def token_gone(self, member_id: str) -> Member | None:
        """A liveliness token went: the member that is now gone, or None if the token was
        nobody's (never named, never alive, or gone already)."""
        self._tokens_before_join.discard(member_id)
        member = self._members.get(member_id)
        if member is None or not member.alive or member.gone:
            return None
        member.alive, member.gone = False, True
        return member

    def present(self, member: Member) -> bool:
        """May lease and report: named, not gone, not quarantined."""
        return not member.gone and member.quarantined is None

    def alive(self) -> list[Member]:
        return [m for m in self._members.values() if m.alive and not m.gone]

    def quarantined(self) -> list[Member]:
        return [m for m in self._members.values() if m.quarantined is not None]

    def _forget_stale(self) -> None:
        """Members that joined and never showed a token, or left and hold nothing."""
        now = self._clock()
        for member_id, member in list(self._members.items()):
            never_seen = not member.alive and not member.gone and (
                now - member.joined_at > JOIN_TIMEOUT)
            if (never_seen or member.gone) and not member.unverified and (
                    member.quarantined is None):
                del self._members[member_id]
