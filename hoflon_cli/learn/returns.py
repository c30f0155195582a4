"""Discounted returns and within-run shifts over a dataset's rows.

Rows must be grouped by run (each run one contiguous block) and in step order within a run, as
every hoflon dataset is (the reader validates it).
"""

from __future__ import annotations

import numpy as np

from hoflon_cli.errors import DatasetError

__all__ = ["run_segments", "discounted_returns", "next_in_run", "last_step_mask"]


def run_segments(run_ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start index and length of each run's contiguous block of rows.

    Raises:
        DatasetError: A run's rows are not contiguous.
    """
    run_ids = np.asarray(run_ids)
    if run_ids.ndim != 1:
        raise ValueError("run_ids must be one-dimensional")
    if len(run_ids) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    change = np.flatnonzero(run_ids[1:] != run_ids[:-1]) + 1
    starts = np.concatenate([[0], change]).astype(np.int64)
    lengths = np.diff(np.concatenate([starts, [len(run_ids)]])).astype(np.int64)
    block_ids = run_ids[starts]
    if len(np.unique(block_ids)) != len(block_ids):
        values, counts = np.unique(block_ids, return_counts=True)
        raise DatasetError(f"rows of run {values[counts > 1][0]} are not contiguous")
    return starts, lengths


def discounted_returns(rewards: np.ndarray, run_ids: np.ndarray, gamma: float) -> np.ndarray:
    """Monte-Carlo discounted return of every row, truncated at the end of its run.

    G_k = Σ_{j=0}^{H−1−k} γ^j r_{k+j}, i.e. G_{H−1} = r_{H−1} and G_k = r_k + γ·G_{k+1}
    within a run of H rows (no bootstrapping past the last row).

    The recursion runs backwards once over the longest run, vectorised across runs (runs are
    right-padded with zero rewards, which leaves every real row's return unchanged).

    Args:
        rewards: Reward of every row, shape (n_rows,).
        run_ids: Run id of every row; each run contiguous, rows in step order.
        gamma: Discount factor in [0, 1].

    Returns:
        float64 array of shape (n_rows,).
    """
    rewards = np.asarray(rewards, dtype=np.float64)
    if rewards.shape != np.shape(run_ids):
        raise ValueError("rewards and run_ids must have the same shape")
    if not 0.0 <= gamma <= 1.0:
        raise ValueError(f"gamma must be in [0, 1], got {gamma}")
    starts, lengths = run_segments(run_ids)
    if len(starts) == 0:
        return np.zeros(0)
    horizon = int(lengths.max())
    # (run, position-in-run) index of each row, then a padded reward matrix
    position = np.arange(len(rewards)) - np.repeat(starts, lengths)
    run_index = np.repeat(np.arange(len(starts)), lengths)
    padded = np.zeros((len(starts), horizon + 1))
    padded[run_index, position] = rewards
    returns = np.zeros_like(padded)
    for k in range(horizon - 1, -1, -1):
        returns[:, k] = padded[:, k] + gamma * returns[:, k + 1]
    return returns[run_index, position]


def last_step_mask(run_ids: np.ndarray) -> np.ndarray:
    """True on the last row of every run."""
    starts, lengths = run_segments(run_ids)
    mask = np.zeros(len(np.asarray(run_ids)), dtype=bool)
    mask[starts + lengths - 1] = True
    return mask


def next_in_run(values: np.ndarray, run_ids: np.ndarray, fill: float = 0.0) -> np.ndarray:
    """values[k+1] for every row k, with ``fill`` on the last row of each run.

    Used for bootstrapped targets r_k + γ·V(s_{k+1}) where V = 0 after a run's last step.
    """
    values = np.asarray(values, dtype=np.float64)
    shifted = np.empty_like(values)
    shifted[:-1] = values[1:]
    if len(values):
        shifted[-1] = fill
    shifted[last_step_mask(run_ids)] = fill
    return shifted
