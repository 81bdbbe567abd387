"""The tick gate: forward only, within bounds, and back on track after a forged tick (brnes.daemons.ticks).

Orders are ``(epoch, episode, phase rank, step)``, ranks start 0, step 1, end 2, stop 3, built
here from the environment's own sequence: ``start``, steps ``0..n-1``, ``end``, the next episode.
"""

from __future__ import annotations

from brnes.daemons.ticks import RECOVER_AFTER, STEP_BOUND, TickGate, Verdict

START, STEP, END, STOP = 0, 1, 2, 3
ACCEPT, REPLAY, FUTURE = Verdict.ACCEPT, Verdict.REPLAY, Verdict.FUTURE


def episode(epoch, ep, steps=4):
    """The orders of one episode as the environment sends them."""
    return [(epoch, ep, START, 0), *[(epoch, ep, STEP, s) for s in range(steps)], (epoch, ep, END, steps)]


def kinds(gate, orders):
    return [gate.admit(o).kind for o in orders]


def test_a_normal_run_is_taken_whole_and_its_duplicates_refused():
    gate = TickGate()
    run = [o for ep in range(3) for o in episode(0, ep)] + [(0, 3, STOP, 0)]
    assert kinds(gate, run) == [ACCEPT] * len(run)
    assert kinds(gate, [run[-1], run[5]]) == [REPLAY, REPLAY]


def test_the_first_tick_is_taken_wherever_the_run_is():
    gate = TickGate()
    assert gate.admit((4, 700, STEP, 33)).kind == ACCEPT  # joined mid-run, after restarts
    assert gate.admit((4, 700, STEP, 34)).kind == ACCEPT


def test_a_restart_goes_to_the_next_epoch_and_back_to_an_earlier_episode():
    gate = TickGate()
    kinds(gate, episode(0, 0) + episode(0, 1)[:3])  # crashed in episode 1
    assert kinds(gate, episode(1, 1)) == [ACCEPT] * 6  # resumed at episode 1, epoch 1
    gate = TickGate()
    kinds(gate, episode(0, 5))
    assert kinds(gate, episode(1, 3)) == [ACCEPT] * 6  # the environment's last complete episode was 2


def test_lost_ticks_within_the_bounds_are_no_matter():
    gate = TickGate()
    gate.admit((0, 0, STEP, 2))
    assert gate.admit((0, 0, STEP, 2 + STEP_BOUND)).kind == ACCEPT
    assert gate.admit((0, 1, STEP, 10)).kind == ACCEPT  # the end and the next start lost
    assert gate.admit((1, 1, START, 0)).kind == ACCEPT  # a restart at once


def test_a_far_future_forged_tick_is_refused_and_the_run_goes_on():
    gate = TickGate()
    kinds(gate, episode(0, 0)[:3])
    for forged in [
        (1_000_000, 0, STEP, 1),
        (1_000_000, 0, START, 0),
        (0, 9, START, 0),
        (0, 0, STEP, 1 + STEP_BOUND + 1),
    ]:
        verdict = gate.admit(forged)
        assert verdict.kind == FUTURE and str(forged) in verdict.why
    assert gate.last == (0, 0, STEP, 1)
    assert kinds(gate, episode(0, 0)[3:] + episode(0, 1)) == [ACCEPT] * 9  # nothing in between taken for it


def test_a_new_epoch_must_begin_with_a_start():
    gate = TickGate()
    gate.admit((0, 3, STEP, 5))
    assert gate.admit((1, 3, STEP, 6)).kind == FUTURE
    assert gate.admit((1, 4, START, 0)).kind == ACCEPT
    gate = TickGate()
    gate.admit((0, 9, END, 40))
    assert gate.admit((1, 10, STOP, 0)).kind == ACCEPT  # a restart of a complete run only says stop


def test_an_in_bounds_forged_tick_is_recovered_from_after_a_few_genuine_ticks():
    gate = TickGate()
    kinds(gate, episode(0, 2)[:2])  # start, step 0
    forged = (1, 2, START, 0)  # a "restart": inside the bounds, nothing tells it from the environment's
    assert gate.admit(forged).kind == ACCEPT
    genuine = episode(0, 2)[2:] + episode(0, 3)
    verdicts = [gate.admit(o) for o in genuine]
    assert [v.kind for v in verdicts[: RECOVER_AFTER - 1]] == [REPLAY] * (RECOVER_AFTER - 1)
    back = verdicts[RECOVER_AFTER - 1]
    assert back.kind == ACCEPT and back.replaced == forged and str(forged) in back.why
    assert [v.kind for v in verdicts[RECOVER_AFTER:]] == [ACCEPT] * (len(genuine) - RECOVER_AFTER)


def test_a_long_gap_is_followed_after_a_few_ticks():
    gate = TickGate()
    gate.admit((0, 0, STEP, 1))
    later = [(0, 7, STEP, s) for s in range(5)]  # out for 7 episodes: beyond every bound
    assert kinds(gate, later) == [FUTURE] * (RECOVER_AFTER - 1) + [ACCEPT] * (5 - RECOVER_AFTER + 1)


def test_a_lone_replay_of_an_old_tick_is_still_refused():
    gate = TickGate()
    run = [o for ep in range(3) for o in episode(0, ep)]
    kinds(gate, run[:10])
    for k in range(10, len(run)):
        assert gate.admit(run[3]).kind == REPLAY  # the attacker's old tick, again and again between genuine ones
        assert gate.admit(run[k]).kind == ACCEPT


def test_refused_ticks_out_of_order_do_not_add_up_to_a_recovery():
    gate = TickGate()
    kinds(gate, episode(0, 5)[:3])
    forged = [(0, 1, STEP, 3), (0, 1, STEP, 1), (0, 2, STEP, 0), (0, 0, STEP, 2), (9, 0, START, 0), (0, 1, START, 0)]
    assert kinds(gate, forged) == [REPLAY, REPLAY, REPLAY, REPLAY, FUTURE, REPLAY]  # never three of them in sequence
    assert gate.last == (0, 5, STEP, 1)


def test_an_accepted_tick_resets_the_count_of_refusals():
    gate = TickGate()
    gate.admit((0, 4, STEP, 10))
    assert kinds(gate, [(0, 2, STEP, 0), (0, 2, STEP, 1)]) == [REPLAY, REPLAY]  # two replays, in order
    assert gate.admit((0, 4, STEP, 11)).kind == ACCEPT  # a genuine tick in between
    assert gate.admit((0, 2, STEP, 2)).kind == REPLAY  # the third replay starts over: no recovery
    assert gate.last == (0, 4, STEP, 11)


def test_a_replay_of_ticks_already_taken_never_makes_the_gate_recover():
    # The run's own ticks, captured and replayed in order (three or more): before, they re-based the gate on the
    # past and agents acted on old ticks. Ticks it took are remembered, so they stay replays.
    from brnes.daemons.ticks import TickGate, Verdict

    gate = TickGate()
    taken = [(0, 0, 1, step) for step in range(10)]
    for order in taken:
        assert gate.admit(order).kind == Verdict.ACCEPT
    for order in taken[2:8]:
        assert gate.admit(order).kind == Verdict.REPLAY
    assert gate.last == taken[-1]
    assert gate.admit((0, 0, 1, 10)).kind == Verdict.ACCEPT  # the genuine next one still comes in
