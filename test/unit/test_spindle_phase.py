"""The phase tracker's consistency check (issue 10): one peer's message moves neither the phase nor the period."""
import math

import pytest

from fts_control.core import params as P
from fts_control.core.spindle_phase import ACCEPTED, FOLLOWED, REJECTED, PhaseTracker

NS = 100_000                        # one sample, ns
PHASE = 50 * NS                     # the simulator's 200 Hz
W = 4.0 * math.pi                   # 120 rpm
TWO_PI = 2.0 * math.pi
DEFAULTS = P.defaults()
FOLLOW = DEFAULTS["safety.stamp_follow"]


def phase(k, w=W):
    return (w * k * PHASE * 1e-9) % TWO_PI, w, k * PHASE


def tracker():
    """As the nodes configure it (the defaults of the table)."""
    tr = PhaseTracker()
    tr.set_plausibility(round(DEFAULTS["max_extrapolation"] * 1e9), FOLLOW, DEFAULTS["safety.phase_tolerance"])
    return tr


def test_a_message_off_the_grid_is_rejected_and_the_period_stays():
    """The fuzz campaign's fake: one message 10 samples ahead, plausible angle and speed, within the window."""
    tr = tracker()
    for k in range(10):
        assert tr.update(*phase(k)) == ACCEPTED
    assert tr.period_ns == PHASE
    th, w, _ = phase(9)
    t_fake = 9 * PHASE + 10 * NS
    assert tr.update((th + W * 10 * NS * 1e-9) % TWO_PI, w, t_fake) == REJECTED     # even with the right angle
    assert tr.update(1.0, W, t_fake + NS) == REJECTED
    assert tr.rejected_inconsistent == 2 and tr.newest_ns == 9 * PHASE and tr.period_ns == PHASE
    assert tr.update(*phase(10)) == ACCEPTED and tr.period_ns == PHASE
    assert tr.update(*phase(12)) == ACCEPTED                  # a lost message (two periods) is on the grid


def test_a_message_on_the_grid_with_the_wrong_angle_is_rejected_and_the_real_one_taken():
    tr = tracker()
    for k in range(10):
        tr.update(*phase(k))
    th, w, t = phase(10)
    assert tr.update((th + 1.0) % TWO_PI, w, t) == REJECTED and tr.rejected_inconsistent == 1
    assert tr.update(th, 1000.0 * w, t) == REJECTED           # a speed step of more than a quarter turn
    assert tr.update(th, w, t) == ACCEPTED                    # the drive's own message of that stamp
    assert tr.select(t) and tr.theta == th


@pytest.mark.parametrize("rpm", [0.0, 60.0, 600.0, 3000.0])
def test_a_speed_step_between_two_messages_is_taken(rpm):
    """A CNC speed change (fts_sim.spindle.set_rpm: the angle continuous, the speed a step) at any time between
    two messages: the angle lies between the extrapolations with the old and the new speed."""
    tr = tracker()
    for k in range(10):
        tr.update(*phase(k))
    w1 = rpm * TWO_PI / 60.0
    for frac in (0.0, 0.3, 1.0):
        t_step = 9 * PHASE + frac * PHASE                       # when the speed changed
        theta = (phase(9)[0] + W * (t_step - 9 * PHASE) * 1e-9 + w1 * (10 * PHASE - t_step) * 1e-9) % TWO_PI
        t2 = tracker()
        for k in range(10):
            t2.update(*phase(k))
        assert t2.update(theta, w1, 10 * PHASE) == ACCEPTED, frac


def test_ripple_and_wrap_around_pass():
    """+-5 % ripple at 0.7 Hz, over many revolutions (the angle wraps): every drive message is taken."""
    from fts_sim.spindle import Spindle
    sp, tr = Spindle(120.0, 0.05, 0.7), tracker()
    for k in range(2000):
        t = k * PHASE * 1e-9
        sp.advance_to(t)
        assert tr.update(sp.theta, sp.omega, k * PHASE) == ACCEPTED, k
    assert tr.rejected_inconsistent == 0


def test_bad_values_are_passed_on_for_the_guard():
    tr = tracker()
    for k in range(10):
        tr.update(*phase(k))
    assert tr.update(math.nan, W, 10 * PHASE) == ACCEPTED      # the receiver's guard rejects the sample
    assert tr.rejected_inconsistent == 0


def test_a_restart_is_followed_and_brings_its_own_period():
    tr = tracker()
    for k in range(1000, 1020):
        tr.update(*phase(k))
    got = [tr.update((W * k * 2 * PHASE * 1e-9) % TWO_PI, W, k * 2 * PHASE) for k in range(FOLLOW)]   # 100 Hz now
    assert got[-1] == FOLLOWED and tr.period_ns == 2 * PHASE and not tr.period_confirmed
    assert tr.update((W * FOLLOW * 2 * PHASE * 1e-9) % TWO_PI, W, FOLLOW * 2 * PHASE) == ACCEPTED
    assert tr.period_confirmed and tr.period_ns == 2 * PHASE


def test_a_message_lost_at_the_start_does_not_fix_a_period_twice_too_long():
    """The reader matched late and lost the stream's second message: the first interval is two periods; it
    stands in until two equal intervals confirm the period, and the drive's messages are all taken."""
    tr = tracker()
    assert tr.update(*phase(0)) == ACCEPTED and tr.update(*phase(2)) == ACCEPTED
    assert tr.period_ns == 2 * PHASE and not tr.period_confirmed
    assert [tr.update(*phase(k)) for k in range(3, 10)] == [ACCEPTED] * 7
    assert tr.period_ns == PHASE and tr.period_confirmed and tr.rejected_inconsistent == 0


def test_a_fake_before_the_period_is_confirmed_is_still_judged_by_its_angle():
    tr = tracker()
    tr.update(*phase(0))
    tr.update(*phase(1))
    assert tr.update(1.0 + phase(1)[0], W, PHASE + 10 * NS) == REJECTED       # 1 rad off
    assert tr.update(*phase(2)) == ACCEPTED and tr.period_confirmed and tr.period_ns == PHASE


def test_the_default_tracker_checks_nothing_and_follows_every_interval():
    tr = PhaseTracker()
    for k in range(3):
        tr.update(*phase(k))
    assert tr.update(1.0, W, 2 * PHASE + 10 * NS) == ACCEPTED and tr.period_ns == 10 * NS
    with pytest.raises(ValueError, match="tolerance"):
        tr.set_plausibility(1e7, 10, 0.0)
