"""The loop's CPU share under the kernel's RT throttling (`rtctl.runtime.rt_budget`): the
cap read from /proc, the share's average, the busy-wait tail dropped and a deadline yielded
near the cap, and the realtime loop skipping exactly the yielded deadlines."""

import pytest

from rtctl.config import load_config
from rtctl.design.pipeline import design_schedule
from rtctl.runtime.rt_budget import MARGIN, SPIN_BAND, RtBudget, throttling_cap

PERIOD_NS = 500_000


def test_the_cap_is_read_from_the_kernel_s_two_settings(tmp_path):
    def cap(runtime, period):
        (tmp_path / "sched_rt_runtime_us").write_text(f"{runtime}\n")
        (tmp_path / "sched_rt_period_us").write_text(f"{period}\n")
        return throttling_cap(tmp_path)

    assert cap(950000, 1000000) == pytest.approx(0.95)
    assert cap(-1, 1000000) is None                   # throttling off
    assert cap(1000000, 1000000) is None              # no cap
    assert throttling_cap(tmp_path / "missing") is None


class _Thread:
    """A thread CPU clock that advances by `busy` per cycle."""

    def __init__(self):
        self.ns = 0

    def __call__(self):
        return self.ns


def _drive(budget, thread, busy_fraction, cycles):
    """Cycles of `busy_fraction` of a period each; yielded deadlines add an idle period.
    Returns the decisions and (CPU ns, wall ns) of the second half."""
    t, decisions, half = 0, [], None
    for i in range(cycles):
        if i == cycles // 2:
            half = (thread.ns, t)
        thread.ns += int(busy_fraction * PERIOD_NS)
        t += PERIOD_NS
        skip, spin = budget.after_cycle(t)
        decisions.append((skip, spin))
        if skip:
            t += PERIOD_NS
    return decisions, (thread.ns - half[0], t - half[1])


@pytest.mark.parametrize("busy", [0.5, 0.75])
def test_a_loop_well_under_the_cap_keeps_its_tail_and_every_deadline(busy):
    thread = _Thread()
    b = RtBudget(0.95, PERIOD_NS, 50_000, thread_ns=thread)
    decisions, _ = _drive(b, thread, busy, 4000)
    assert b.share == pytest.approx(busy, rel=1e-3)
    assert not any(skip for skip, _ in decisions)
    assert all(spin == 50_000 for _, spin in decisions)


@pytest.mark.parametrize("busy", [0.85, 0.9, 0.96, 1.0])
def test_near_the_cap_the_tail_goes_and_deadlines_are_yielded_never_two_in_a_row(busy):
    """A cycle costing 85–100 % of the period (the loop's own share would reach the 95 % cap
    within the second, and the kernel would stop it for the rest): the share settles at the
    target, the tail is off, and no two deadlines in a row are yielded."""
    thread = _Thread()
    b = RtBudget(0.95, PERIOD_NS, 50_000, thread_ns=thread)
    decisions, (cpu_ns, wall_ns) = _drive(b, thread, busy, 8000)
    skips = [skip for skip, _ in decisions]
    assert not any(a and b_ for a, b_ in zip(skips, skips[1:], strict=False))
    late = decisions[4000:]
    assert all(spin == 0 for _, spin in late) == (busy >= 0.95 - MARGIN - SPIN_BAND)
    if busy > b.target:
        assert any(skips)
        # what the kernel counts, the CPU time over the wall time, stays under the target
        # (and so under the cap) without giving up more than a tenth of it
        assert b.target - 0.1 <= cpu_ns / wall_ns <= b.target
    else:
        assert not any(skips) and cpu_ns / wall_ns == pytest.approx(busy, rel=1e-3)


class _Clock:
    """A realtime clock whose sleeps land exactly on the deadline."""

    simulated = False

    def __init__(self):
        self.t = 0
        self.busy_wait_ns = 50_000

    def now_ns(self):
        return self.t

    def sleep_until(self, deadline_ns):
        self.t = max(self.t, deadline_ns)
        return self.t


class _EveryFifth:
    """A budget that yields after every fifth cycle (tail 0 then)."""

    def __init__(self):
        self.n = 0

    def after_cycle(self, now_ns):
        self.n += 1
        return (self.n % 5 == 0), 0 if self.n % 5 == 0 else 50_000


def test_the_realtime_loop_skips_exactly_the_yielded_deadlines(tmp_path):
    import can

    from rtctl.runtime.busio import BusIO
    from rtctl.runtime.loop import ControlLoop

    cfg = load_config(None, ['reference.sync="time"', "reference.duration_s=0.08",
                             "reference.ramp_s=0.02"])
    sched = design_schedule(cfg)
    bus = can.Bus(interface="virtual", channel=f"rt-budget-{id(tmp_path)}")
    ran = []
    try:
        clock = _Clock()
        loop = ControlLoop(cfg, sched, BusIO(bus, cfg.can), clock, None)
        loop.rt_budget = _EveryFifth()
        loop.cycle = lambda k, t_ns, lateness_ns=0, overrun=False: ran.append((k, overrun))
        loop.run(lambda: False, max_cycles=30)
    finally:
        bus.shutdown()
    ks = [k for k, _ in ran]
    # after cycles 4, 9, 14, … one deadline is skipped: 0-4, 6-10, 12-16, …
    assert ks[:10] == [0, 1, 2, 3, 4, 6, 7, 8, 9, 10]
    assert [o for k, o in ran][:7] == [False] * 5 + [True, False]
    assert loop.counters.rt_yields == len(ran) // 5          # one after every fifth cycle
    # each yielded deadline that a cycle followed is a missed one (the last: none followed)
    assert loop.counters.overruns == sum(o for _, o in ran) == len(ran) // 5 - 1 + (
        len(ran) % 5 != 0)
