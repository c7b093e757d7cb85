"""The pour outcome has the paper's shape: nothing below the critical tilt, everything for
long steep pours, a smooth but strongly nonlinear map in between, spill when the stream
misses the moving cup."""

from __future__ import annotations

from functools import cache

from sim.config import ScaleConfig, SimConfig
from sim.pour import PourOutcome, PourSim
from sim.synthetic import TiltProfile, synthetic_pour_plan

_CFG = SimConfig(scale=ScaleConfig(interface=None))


@cache
def _pour(t_f: float, rate_f: float, t_s: float, back_m: float = 0.03) -> PourOutcome:
    plan = synthetic_pour_plan(_CFG, TiltProfile(t_f=t_f, rate_f=rate_f, t_s=t_s),
                               back_m=back_m)
    with PourSim(_CFG) as sim:
        return sim.run(plan)


def test_nothing_pours_below_the_critical_tilt() -> None:
    o = _pour(1.5, 0.9, 2.0)  # peaks at 1.35 rad, below the full bottle's ~1.43 rad
    assert o.cup_g == 0.0
    assert o.spilled_g == 0.0
    assert o.bottle_g == 450.0


def test_a_long_steep_pour_empties_the_bottle() -> None:
    o = _pour(1.5, 1.3, 5.0)
    assert o.bottle_g < 15.0
    assert o.cup_g + o.spilled_g > 435.0
    assert o.cup_g > 300.0


def test_the_map_in_between_is_monotone_smooth_and_nonlinear() -> None:
    by_time = [_pour(1.5, 1.3, t_s).cup_g for t_s in (0.5, 2.0, 2.1, 5.0)]
    short, mid, mid_plus, long = by_time
    assert 40.0 < short < mid < long
    assert abs(mid_plus - mid) < 25.0  # locally smooth
    # Diminishing returns of holding longer: the head, hence the flow, drops.
    assert (long - mid) / 3.0 < 0.85 * (mid - short) / 1.5
    by_rate = [_pour(1.5, rate, 1.0).cup_g for rate in (0.9, 1.2, 1.3)]
    assert by_rate[0] == 0.0
    assert 50.0 < by_rate[1] < by_rate[2]


def test_a_misaimed_stream_spills() -> None:
    aimed = _pour(1.5, 1.3, 2.0, back_m=0.03)
    misaimed = _pour(1.5, 1.3, 2.0, back_m=0.06)
    assert aimed.spilled_g <= 15.0
    assert misaimed.spilled_g >= 30.0
    for o in (aimed, misaimed):
        assert abs(o.cup_g + o.spilled_g + o.bottle_g - 450.0) < 0.5  # scale's rounding
