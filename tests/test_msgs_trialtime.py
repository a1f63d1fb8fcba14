"""Trial seconds: the same float seconds for a trial whatever its stamp epoch."""

from stack.msgs.trialtime import TrialSeconds


def test_trial_seconds_count_from_the_whole_second_of_the_first_stamp_and_restart_on_reset():
    seconds = TrialSeconds()
    assert seconds(41_050_000_000) == 0.05  # the first stamp fixes the origin at its whole second: 41 s
    assert seconds(41_000_000_000) == 0.0
    assert seconds(43_500_000_000) == 2.5
    seconds.reset()
    assert seconds(60_000_000_000) == 0.0 and seconds(60_100_000_000) == (100_000_000) * 1e-9


def test_differences_of_trial_seconds_have_the_same_bits_at_any_epoch():
    stamps = [k * 50_000_000 + j * 5_000_000 for k in range(400) for j in (0, 3)]
    runs = []
    for epoch_s in (0, 17, 3_717, 86_400):
        seconds = TrialSeconds()
        t = [seconds(epoch_s * 10**9 + s) for s in stamps]
        runs.append([b - a for a, b in zip(t, t[1:])] + t)
    assert all(r == runs[0] for r in runs)
    # what it replaces: float seconds of the absolute stamp do not
    absolute = [[(epoch_s * 10**9 + s) * 1e-9 for s in stamps] for epoch_s in (0, 3_717)]
    diffs = [[b - a for a, b in zip(t, t[1:])] for t in absolute]
    assert diffs[0] != diffs[1]
