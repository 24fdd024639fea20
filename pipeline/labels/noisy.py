"""The noisy oracle: scripted labels with an exact fraction of the decided ones flipped (paper: 10, 20, 30%)."""

from __future__ import annotations

import numpy as np

NOISE_STREAM = 1  # seeds the flips apart from the pair sampler


def flip_labels(labels: np.ndarray, fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Flip ``round(fraction * D)`` of the ``D`` decided labels (1 <-> 0), chosen uniformly; ties (0.5)
    have no opposite and are never chosen, so the mask holds exactly the labels that changed.

    Returns the noisy labels and the boolean mask of flipped positions.
    """
    rng = np.random.default_rng([seed, NOISE_STREAM])
    decided = np.flatnonzero(labels != 0.5)
    flipped = np.zeros(len(labels), dtype=bool)
    flipped[decided[rng.choice(len(decided), int(round(fraction * len(decided))), replace=False)]] = True
    noisy = np.where(flipped, 1.0 - labels, labels).astype(np.float32)
    return noisy, flipped
