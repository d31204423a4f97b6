"""A token bucket: how the nodes bound their ``bad_message`` events (a flood of malformed
messages must not become a flood of events). One small class with one home, used by the
controller's loop (antisway/control_loop.py) and the sim node (antisway/sim_node.py)."""

from __future__ import annotations


class RateLimit:
    """:meth:`allow` is true at most ``rate`` times per second on average, with bursts of
    up to ``rate`` (the bucket starts full). Not thread-safe: hold a lock if it is shared.

    Args:
        rate: tokens per second, and the bucket's size (> 0).
    """

    def __init__(self, rate: float) -> None:
        self.rate = rate
        self.tokens = rate
        self.at: float | None = None

    def allow(self, now: float) -> bool:
        """Whether one more event may go out at ``now`` (any monotonic clock, s)."""
        if self.at is not None:
            self.tokens = min(self.rate, self.tokens + (now - self.at) * self.rate)
        self.at = now
        if self.tokens < 1:
            return False
        self.tokens -= 1
        return True
