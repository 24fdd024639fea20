"""Relabel the target's offline dataset with a trained reward model, as PT does for IQL.

Transition t of an episode gets the per-step reward (the mean branch for RPT) that the model
predicts at t from the window of its previous H steps of the same episode, ``[t - H + 1, t]``. The
first H - 1 steps of an episode have a shorter history: they read position t of the episode's
first window ``[0, H - 1]``, which is the same thing because the trunk is causal (the state token
of step t sees only steps <= t) and timesteps are positions within the window. An episode shorter
than H (a fast Robomimic demo) fills its window by repeating its last step after its end: by the
same causality no real step reads the padding.

Normalisation (PT's ``normalize`` for IQL on non-AntMaze tasks): ``r * L / (R_max - R_min)``
with L the episode length and R the returns of the dataset's episodes under the raw reward.
"""

from __future__ import annotations

import numpy as np
import torch
from tqdm import tqdm

from pipeline.reward.transformer import SeedEnsemble


def window_starts(episode_id: np.ndarray, length: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For every transition: start index of its window, its position inside that window, and the
    last index of its episode (a window never reads past it)."""
    n = len(episode_id)
    change = np.flatnonzero(np.diff(episode_id) != 0) + 1
    bounds = np.concatenate([[0], change, [n]])
    starts, offsets, lasts = (np.empty(n, dtype=np.int64) for _ in range(3))
    for begin, end in zip(bounds[:-1], bounds[1:]):
        t = np.arange(begin, end)
        starts[begin:end] = np.maximum(begin, t - length + 1)
        offsets[begin:end] = t - starts[begin:end]
        lasts[begin:end] = end - 1
    return starts, offsets, lasts


@torch.no_grad()
def predict_rewards(ens: SeedEnsemble, observations: np.ndarray, actions: np.ndarray, episode_id: np.ndarray,
                    batch: int, device: str = "cpu", progress: bool = True) -> np.ndarray:
    """Per-step rewards (S, N) of every transition, every seed at once, one window per unique start
    (``batch`` windows per forward pass: params ``pt.relabel_batch``). An episode's first window
    gives every step it covers; every later window gives only its last step, so those run the
    last block for the last token alone (``last_only``: ~5x less work per window)."""
    length = ens.arch.segment_length
    starts, offsets, lasts = window_starts(episode_id, length)
    unique, first, inverse = np.unique(starts, return_index=True, return_inverse=True)
    episode_first = offsets[first] == 0  # the window starting at its episode's first step
    obs = torch.as_tensor(observations, device=device)
    act = torch.as_tensor(actions, device=device)
    ens.train(False)
    full = _window_rewards(ens, obs, act, unique[episode_first], lasts[first][episode_first], batch, device, False, progress)
    last = _window_rewards(ens, obs, act, unique[~episode_first], lasts[first][~episode_first], batch, device, True, progress)
    slot = np.empty(len(unique), dtype=np.int64)  # each window's row in its own group
    slot[episode_first] = np.arange(episode_first.sum())
    slot[~episode_first] = np.arange((~episode_first).sum())
    window = inverse.reshape(-1)
    from_first = episode_first[window]
    rewards = np.empty((ens.size, len(window)), dtype=np.float32)
    rewards[:, from_first] = full[:, slot[window[from_first]], offsets[from_first]]
    rewards[:, ~from_first] = last[:, slot[window[~from_first]], 0]
    return rewards


@torch.no_grad()
def _window_rewards(ens: SeedEnsemble, obs: torch.Tensor, act: torch.Tensor, starts: np.ndarray, lasts: np.ndarray,
                    batch: int, device: str, last_only: bool, progress: bool) -> np.ndarray:
    """Rewards (S, W, H) of the windows at ``starts`` (S, W, 1 with ``last_only``); a window never
    reads past its episode's last step ``lasts`` (a short episode repeats it)."""
    steps = torch.arange(ens.arch.segment_length, device=device)
    window_last = torch.as_tensor(lasts, device=device)
    out = [np.zeros((ens.size, 0, 1 if last_only else len(steps)), dtype=np.float32)]
    label = "relabel (last steps)" if last_only else "relabel (episode starts)"
    for begin in tqdm(range(0, len(starts), batch), desc=label, unit="batch", disable=not progress):
        index = torch.as_tensor(starts[begin : begin + batch], device=device)[:, None] + steps
        index = torch.minimum(index, window_last[begin : begin + batch, None])
        out.append(ens(obs[index], act[index], shared_inputs=True, last_only=last_only)["reward"].cpu().numpy())
    return np.concatenate(out, axis=1).astype(np.float32)
