"""The receiving end's bookkeeping: apply each message once, notice reordering.

Sequence numbers are per sender and key (`Publisher.next_seq`). A copy of a message already
applied is a duplicate and is dropped; a message older than the newest one applied arrived out
of order (it is still applied once: the caller decides whether a late value is useful)."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class SequenceTracker:
    applied: dict[str, set[int]] = field(default_factory=dict)
    newest: dict[str, int] = field(default_factory=dict)
    duplicates: int = 0
    reordered: int = 0

    def accept(self, sender: str, seq: int) -> bool:
        """True if this (sender, seq) should be applied; False for a duplicate."""
        seen = self.applied.setdefault(sender, set())
        if seq in seen:
            self.duplicates += 1
            return False
        seen.add(seq)
        if seq < self.newest.get(sender, -1):
            self.reordered += 1
        self.newest[sender] = max(seq, self.newest.get(sender, -1))
        return True
