"""Garbage collection off the control path (antisway/daemon.py): a node's safe point
runs the collection CPython's rule calls for, and frees cyclic garbage there."""

from __future__ import annotations

import gc
import math
import weakref

import pytest

from antisway import daemon


@pytest.fixture
def no_automatic_collection():
    """The automatic collector off for the test (it could free the cycle first)."""
    enabled = gc.isenabled()
    gc.disable()
    yield
    if enabled:
        gc.enable()


class _Cycle:
    def __init__(self) -> None:
        self.me = self


def test_cyclic_garbage_waits_for_the_safe_point_and_goes_there(
    monkeypatch, no_automatic_collection
):
    gc.collect()
    ref = weakref.ref(_Cycle())
    assert ref() is not None  # a cycle: its count never drops to zero by itself
    threshold = gc.get_threshold()[0]
    monkeypatch.setattr(daemon.gc, "get_count", lambda: (int(0.4 * threshold), 0, 0))
    daemon.collect_due()  # not due yet: nothing collected
    assert ref() is not None
    monkeypatch.setattr(daemon.gc, "get_count", lambda: (threshold // 2, 0, 0))
    daemon.collect_due()
    assert ref() is None


@pytest.mark.parametrize(
    ("counts", "after", "size", "expected"),
    [
        ((350, 0, 0), None, 0, [0]),
        ((350, 10, 0), None, 0, [1]),
        ((350, 10, 10), None, 1000, [2]),  # no full collection yet: one now
        ((350, 10, 10), 1000, 1300, [2]),  # grown by more than a quarter
        ((350, 10, 10), 1000, 1200, [1]),  # by less: CPython skips the full one too
        ((349, 10, 10), None, 1000, []),  # below the safe point's share: nothing
    ],
)
def test_the_generation_collected_follows_cpythons_rule(monkeypatch, counts, after, size, expected):
    collected: list[int] = []
    monkeypatch.setattr(daemon.gc, "get_count", lambda: counts)
    monkeypatch.setattr(daemon.gc, "get_threshold", lambda: (700, 10, 10))
    monkeypatch.setattr(daemon.gc, "get_objects", lambda generation=None: [None] * size)
    monkeypatch.setattr(daemon.gc, "collect", lambda generation=2: collected.append(generation))
    monkeypatch.setattr(daemon, "_oldest_after", [after])
    monkeypatch.setattr(daemon, "_oldest_checked", [-math.inf])
    daemon.collect_due()
    assert collected == expected


def test_the_oldest_generation_is_looked_at_once_a_minute_at_most(monkeypatch):
    """Listing it takes milliseconds: between two looks a due full collection waits, and
    the middle one runs."""
    collected: list[int] = []
    looked: list[int] = []
    monkeypatch.setattr(daemon.gc, "get_count", lambda: (350, 10, 10))
    monkeypatch.setattr(daemon.gc, "get_threshold", lambda: (700, 10, 10))
    monkeypatch.setattr(
        daemon.gc, "get_objects", lambda generation=None: looked.append(1) or [None] * 1000
    )
    monkeypatch.setattr(daemon.gc, "collect", lambda generation=2: collected.append(generation))
    monkeypatch.setattr(daemon, "_oldest_after", [1000])
    monkeypatch.setattr(daemon, "_oldest_checked", [-math.inf])
    daemon.collect_due()
    daemon.collect_due()
    assert collected == [1, 1] and len(looked) == 1
