"""Discounted returns and within-run shifts, with numbers worked by hand."""

from __future__ import annotations

import numpy as np
import pytest

from hoflon_cli.errors import DatasetError
from hoflon_cli.learn.returns import (
    discounted_returns,
    last_step_mask,
    next_in_run,
    run_segments,
)


def test_hand_worked_returns_truncate_at_each_run_end() -> None:
    # run 0: r = 1, 2, 3; run 1: r = 4, 5; gamma = 0.5
    # G(run 0) = [1 + 0.5*2 + 0.25*3, 2 + 0.5*3, 3] = [2.75, 3.5, 3]
    # G(run 1) = [4 + 0.5*5, 5] = [6.5, 5]  (nothing leaks from run 1 into run 0's last row)
    rewards = np.array([1.0, 2.0, 3.0, 4.0, 5.0])
    run_ids = np.array([0, 0, 0, 1, 1])
    np.testing.assert_allclose(
        discounted_returns(rewards, run_ids, 0.5), [2.75, 3.5, 3.0, 6.5, 5.0]
    )


def test_gamma_zero_and_one() -> None:
    rewards = np.array([1.0, -2.0, 3.0, 10.0])
    run_ids = np.array([4, 4, 9, 9])
    np.testing.assert_allclose(discounted_returns(rewards, run_ids, 0.0), rewards)
    np.testing.assert_allclose(discounted_returns(rewards, run_ids, 1.0), [-1.0, -2.0, 13.0, 10.0])


def test_gamma_point_nine_at_the_episode_end() -> None:
    # the last three rows of a run: r = 10, 0, 20 -> G = [10 + 0.81*20, 0.9*20, 20]
    rewards = np.array([10.0, 0.0, 20.0, 7.0])
    run_ids = np.array([0, 0, 0, 1])
    np.testing.assert_allclose(discounted_returns(rewards, run_ids, 0.9), [26.2, 18.0, 20.0, 7.0])


def test_matches_a_naive_double_loop_on_uneven_runs() -> None:
    rng = np.random.default_rng(0)
    lengths = [5, 1, 12, 3]
    run_ids = np.repeat([3, 0, 7, 1], lengths)  # contiguous, not sorted
    rewards = rng.normal(size=len(run_ids))
    expected = []
    start = 0
    for length in lengths:
        block = rewards[start : start + length]
        for k in range(length):
            expected.append(sum(0.9**j * block[k + j] for j in range(length - k)))
        start += length
    np.testing.assert_allclose(discounted_returns(rewards, run_ids, 0.9), expected, rtol=1e-12)


def test_non_contiguous_runs_are_refused() -> None:
    with pytest.raises(DatasetError, match="rows of run 0 are not contiguous"):
        discounted_returns(np.ones(4), np.array([0, 1, 0, 1]), 0.9)


def test_bad_arguments() -> None:
    with pytest.raises(ValueError, match="gamma"):
        discounted_returns(np.ones(2), np.zeros(2), 1.5)
    with pytest.raises(ValueError, match="same shape"):
        discounted_returns(np.ones(3), np.zeros(2), 0.9)
    assert discounted_returns(np.zeros(0), np.zeros(0, dtype=int), 0.9).shape == (0,)


def test_segments_shift_and_last_step() -> None:
    run_ids = np.array([2, 2, 2, 5, 5])
    starts, lengths = run_segments(run_ids)
    np.testing.assert_array_equal(starts, [0, 3])
    np.testing.assert_array_equal(lengths, [3, 2])
    np.testing.assert_array_equal(last_step_mask(run_ids), [False, False, True, False, True])
    # V(s_{k+1}) with V = 0 after each run's last step
    np.testing.assert_allclose(
        next_in_run(np.array([1.0, 2.0, 3.0, 4.0, 5.0]), run_ids), [2.0, 3.0, 0.0, 5.0, 0.0]
    )
