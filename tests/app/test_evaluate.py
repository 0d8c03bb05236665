"""Evaluation's arithmetic: the primitive cap and the split into hard and easy halves."""

from app.training.declutter import EvalResult, SplitResult, action_cap


def test_the_primitive_cap_leaves_room_for_every_supporting_episode():
    # each episode's 3 pre-primitive tries and its act, then the main pick
    assert (action_cap(3), action_cap(12), action_cap(0)) == (13, 49, 1)
    assert action_cap(2, max_pre_attempts=1) == 5


def test_a_split_evaluation_weighs_its_halves_evenly():
    split = SplitResult(
        {"unreachable": EvalResult(40, 10, support_actions=80), "reachable": EvalResult(60, 60)}
    )
    assert (split.episodes, split.successes, split.support_actions) == (100, 70, 80)
    assert split.rate == (0.25 + 1.0) / 2  # not 70 / 100: each half weighs a half
    lo, hi = split.wilson()
    parts = [r.wilson() for r in split.parts.values()]
    assert lo == (parts[0][0] + parts[1][0]) / 2 and hi == (parts[0][1] + parts[1][1]) / 2
    assert lo < split.rate < hi
