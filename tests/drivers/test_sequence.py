"""Sequence bookkeeping of a source: duplicates, reordering, gaps, outliers, restarts."""

from drivers.base import SequenceTracker, new_counters


def feed(seqs, window=64):
    t, c = SequenceTracker(window), new_counters()
    passed = [s for s in seqs if t.check(s, c)]
    return passed, c


def test_duplicates_are_dropped_and_reordering_and_gaps_counted():
    passed, c = feed([0, 1, 2, 2, 4, 3, 7, 1])
    assert passed == [0, 1, 2, 4, 3, 7]
    assert (c["duplicates"], c["out_of_order"], c["gaps"]) == (2, 1, 2)  # 5 and 6 missing


def test_one_corrupt_number_passes_untracked_and_derails_nothing():
    passed, c = feed([0, 1, 2, 10**9, 3, 3, 4])
    assert passed == [0, 1, 2, 10**9, 3, 4]
    assert (c["duplicates"], c["restarts"], c["gaps"]) == (1, 0, 0)


def test_a_sender_that_starts_over_is_followed_after_two_samples():
    passed, c = feed(list(range(1000, 1100)) + [0, 1, 2, 2])
    assert passed[-3:] == [0, 1, 2] and c["restarts"] == 1 and c["duplicates"] == 1
