"""Confidence intervals of the numbers the tables report: a seeded percentile bootstrap of
the mean over simulations, and of the mean paired difference of two policies on the same
worlds (docs/design.md §14)."""

from __future__ import annotations

import numpy as np

RESAMPLES = 10_000


def bootstrap_ci95(values, seed: int, resamples: int = RESAMPLES) -> np.ndarray:
    """The 95 % percentile-bootstrap interval of the mean over the leading axis.

    values: (S, ...) one entry per simulation -> (2, ...) [low, high]. The `resamples`
    resamples of the S simulations (with replacement) are drawn from
    `np.random.default_rng(seed)` as `integers(0, S, (resamples, S))`, so an interval is
    reproducible; each resample is counted instead of gathered, so a curve (S, T+1)
    needs no (resamples, S, T+1) array.
    """
    values = np.asarray(values, np.float64)
    count = values.shape[0]
    picks = np.random.default_rng(seed).integers(0, count, (resamples, count))
    times_picked = np.zeros((resamples, count))
    np.add.at(times_picked, (np.arange(resamples)[:, None], picks), 1.0)
    means = times_picked @ values.reshape(count, -1) / count
    return np.percentile(means, [2.5, 97.5], axis=0).reshape(2, *values.shape[1:])


def paired_difference(values, reference, seed: int, resamples: int = RESAMPLES):
    """(mean, [low, high]) of `values - reference`, one entry per simulation of the same
    worlds: the mean paired difference and its 95 % percentile-bootstrap interval
    (`bootstrap_ci95` of the differences, so the resamples pick whole pairs)."""
    differences = np.asarray(values, np.float64) - np.asarray(reference, np.float64)
    return float(np.mean(differences)), bootstrap_ci95(differences, seed, resamples).tolist()
