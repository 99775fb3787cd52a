"""A walk streamed in chunks by an engine's stepper, the tests' way of comparing its block steps with its steps."""

from __future__ import annotations

from engine.engines.base import Stepper
from engine.generate import make_stepper
from engine.robots.params import TALOS
from engine.streaming import OnlineSession


def walk_in_chunks(engine: str, plan, stored, options: dict, chunk: int, per_sample: bool) -> OnlineSession:
    """The session of ``plan`` walked to its end in chunks of ``chunk`` samples by ``engine``'s stepper on TALOS
    with the stored model ``stored``; ``per_sample`` replaces its block steps by the base class's steps one by one
    (the reference the block steps must equal)."""
    st = make_stepper(engine, TALOS, plan.sampling_period, options, model=stored)
    if per_sample:
        st.steps = lambda r, f, c: Stepper.steps(st, r, f, c)  # type: ignore[method-assign]
    s = OnlineSession(plan, TALOS, st)
    while not s.done:
        s.next_chunk(chunk)
    return s
