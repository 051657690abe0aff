"""The runtime's fixed-rate loop on an injected clock (agent/runtime.py run_loop): periods
at the control rate, a stall reported once and never made up by a burst of steps."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from agent.runtime import RunOptions, run_loop


@dataclass
class FakeRuntime:
    clock: list[float]
    stall_at: int
    stall_s: float
    dt: float = 0.05
    opt: Any = field(default_factory=lambda: RunOptions(vehicle_id=0))
    steps: list[float] = field(default_factory=list)
    events: list[tuple[str, str]] = field(default_factory=list)

    def step(self) -> None:
        self.steps.append(self.clock[0])
        self.clock[0] += 0.004  # the step's own cost
        if len(self.steps) == self.stall_at:
            self.clock[0] += self.stall_s  # e.g. the machine froze

    def event(self, kind: str, text: str, severity: str = "info") -> None:
        self.events.append((kind, text))


def test_fixed_rate_and_stall_without_catch_up() -> None:
    clock = [1000.0]
    rt = FakeRuntime(clock, stall_at=20, stall_s=2.0)

    def sleep(s: float) -> None:
        assert s >= 0
        clock[0] += s

    run_loop(rt, should_stop=lambda: len(rt.steps) >= 60,  # type: ignore[arg-type]
             monotonic=lambda: clock[0], sleep=sleep)
    t = rt.steps
    gaps = [b - a for a, b in zip(t, t[1:], strict=False)]
    # before the stall: exactly the control period
    assert all(abs(g - 0.05) < 1e-9 for g in gaps[:18])
    # the stall: one long gap, reported once as loop_stalled
    assert [k for k, _ in rt.events] == ["loop_stalled"]
    assert max(gaps) > 2.0
    # after it the schedule restarts from now: no burst of catch-up steps
    assert all(g >= 0.05 - 1e-9 for g in gaps[20:])
