"""A SIGINT whose KeyboardInterrupt lands in a weakref callback is dropped by Python (the H200 run of 2026-12-24
that settled on past its `timeout -s INT`): sim.interrupts remembers it and the settle loop stops a frame later."""

import gc
import signal
import weakref

import numpy as np
import pytest
from test_stability import FAST

# the dropped KeyboardInterrupt is the point: pytest reports it as an unraisable exception
pytestmark = pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")

from sim.interrupts import raise_if_requested, stop_on_sigint
from sim.scene import ClothMaterial, ContactSettings
from sim.settle import BatchSettler


class _Thing:
    pass


def _swallowed_sigint() -> None:
    """Deliver a SIGINT inside a weakref callback, where Python prints the KeyboardInterrupt and drops it."""
    thing = _Thing()
    keep = weakref.ref(thing, lambda _ref: signal.raise_signal(signal.SIGINT))
    del thing
    gc.collect()
    assert keep() is None


def test_a_sigint_lost_in_a_callback_is_still_raised_by_the_check():
    """Fails when the handler does not remember the request (the check raises nothing), or when Python stops
    dropping exceptions in callbacks (then the first line raises, and this test's premise is gone)."""
    with stop_on_sigint():
        _swallowed_sigint()  # no exception escapes: this is the lost Ctrl-C
        with pytest.raises(KeyboardInterrupt):
            raise_if_requested()
    raise_if_requested()  # outside the context the request is forgotten: a later command starts clean


@pytest.mark.integration
def test_the_settle_stream_stops_on_a_lost_sigint(character, tiny):
    """Fails when run_stream does not check the request: the stream would settle both poses to the end."""
    s = BatchSettler(tiny.vertices, tiny.faces, character, 2, ClothMaterial(), ContactSettings(), FAST, "cpu")
    poses = np.repeat(character.bind_rotations[None], 2, axis=0)
    with stop_on_sigint():
        _swallowed_sigint()
        with pytest.raises(KeyboardInterrupt):
            s.run_stream(tiny.rest, poses)
    assert s.take_stats().frames <= 1  # stopped before (or at) its first frame, not after settling
