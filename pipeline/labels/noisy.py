"""The noisy oracle: scripted labels with an exact fraction flipped (paper: 10, 20, 30%)."""

from __future__ import annotations

import numpy as np

NOISE_STREAM = 1  # seeds the flips apart from the pair sampler


def flip_labels(labels: np.ndarray, fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Flip ``round(fraction * P)`` labels chosen uniformly (1 <-> 0; a tie 0.5 stays 0.5).

    Returns the noisy labels and the boolean mask of flipped positions.
    """
    rng = np.random.default_rng([seed, NOISE_STREAM])
    flipped = np.zeros(len(labels), dtype=bool)
    flipped[rng.choice(len(labels), int(round(fraction * len(labels))), replace=False)] = True
    noisy = np.where(flipped, 1.0 - labels, labels).astype(np.float32)
    return noisy, flipped
