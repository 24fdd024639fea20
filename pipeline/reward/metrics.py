"""A trained reward ensemble's metrics: held-out and all-pairs accuracy, return correlations, success separation."""

from __future__ import annotations

import numpy as np
from scipy import stats

from pipeline.config import RPTConfig
from pipeline.reward.train import PreferenceData, TrainResult, segment_score
from pipeline.reward.transformer import SeedEnsemble

__all__ = ["reward_metrics", "segment_predictions", "success_separation", "with_success_separation"]


def segment_predictions(ens: SeedEnsemble, data: PreferenceData, rpt: RPTConfig, batch: int, device: str) -> tuple[np.ndarray, np.ndarray]:
    """Per seed, for every candidate segment: Bradley-Terry score and summed per-step reward (S, K)."""
    import torch

    ens.train(False)
    scores, sums = [], []
    with torch.no_grad():
        for begin in range(0, len(data.seg_obs), batch):
            obs = torch.as_tensor(data.seg_obs[begin : begin + batch], device=device)
            act = torch.as_tensor(data.seg_act[begin : begin + batch], device=device)
            out = ens(obs, act, shared_inputs=True)
            scores.append(segment_score(out, rpt).cpu().numpy())
            sums.append(out["reward"].sum(-1).cpu().numpy())
    return np.concatenate(scores, axis=1), np.concatenate(sums, axis=1)


def _pair_accuracy(score: np.ndarray, first: np.ndarray, second: np.ndarray, label: np.ndarray) -> float:
    decided = label != 0.5
    if not decided.any():
        return float("nan")
    predicted = (score[second] > score[first]).astype(np.float32)
    return float((predicted[decided] == label[decided]).mean())


def _all_pairs_accuracy(score: np.ndarray, truth: np.ndarray) -> float:
    """Share of candidate-segment pairs (distinct true returns) that the scores order correctly."""
    i, j = np.triu_indices(len(truth), k=1)
    decided = truth[i] != truth[j]
    return float(((score[j] > score[i]) == (truth[j] > truth[i]))[decided].mean())


def reward_metrics(result: TrainResult, data: PreferenceData, scores: np.ndarray, sums: np.ndarray) -> dict:
    """Metrics per seed and their mean: held-out accuracy against the labels and the oracle,
    oracle accuracy over all candidate pairs, Pearson/Spearman of predicted vs true segment returns."""
    per_seed = []
    for row, seed in enumerate(result.seeds):
        val = result.val_idx[row]
        f, s = data.first[val], data.second[val]
        per_seed.append({
            "seed": seed,
            "heldout_accuracy": _pair_accuracy(scores[row], f, s, data.label[val]),
            "heldout_oracle_accuracy": _pair_accuracy(scores[row], f, s, data.oracle[val]),
            "train_label_accuracy": _pair_accuracy(scores[row], data.first[result.train_idx[row]],
                                                   data.second[result.train_idx[row]], data.label[result.train_idx[row]]),
            "oracle_accuracy_all_pairs": _all_pairs_accuracy(scores[row], data.seg_return),
            "return_pearson": float(stats.pearsonr(sums[row], data.seg_return).statistic),
            "return_spearman": float(stats.spearmanr(sums[row], data.seg_return).statistic),
            "checkpoint_epoch": int(result.checkpoint_epoch[row]),
            "checkpoint_heldout_loss": float(result.checkpoint_val_loss[row]),
        })
    keys = [k for k in per_seed[0] if k not in ("seed", "checkpoint_epoch")]
    summary = {k: float(np.mean([p[k] for p in per_seed])) for k in keys}
    summary.update({f"{k}_std": float(np.std([p[k] for p in per_seed])) for k in ("heldout_accuracy", "oracle_accuracy_all_pairs", "return_pearson")})
    decided = (data.oracle != 0.5) & (data.label != 0.5)
    summary["label_oracle_agreement"] = float((data.label[decided] == data.oracle[decided]).mean())  # label quality
    return {**summary, "num_labels": int(data.num_pairs), "num_seeds": len(per_seed), "per_seed": per_seed}


def success_separation(rewards: np.ndarray, episode_id: np.ndarray, success: np.ndarray) -> float | None:
    """P(the reward at a step before the first success of an episode that succeeds > the reward at a
    step of an episode that never succeeds), ties counting half: the Mann-Whitney AUC over all such
    step pairs. Whether a reward prefers the competent episodes' approach to the failing episodes'
    behaviour; found after the fact on the quick pair, it tracked IQL's success across reward models
    where oracle accuracy did not (README: Results). None without both kinds of episode."""
    pre, failed = _pre_success_and_failed_steps(episode_id, success)
    if not len(pre) or not len(failed):
        return None
    ranks = stats.rankdata(np.concatenate([rewards[pre], rewards[failed]]))
    wins = ranks[: len(pre)].sum() - len(pre) * (len(pre) + 1) / 2
    return float(wins / (len(pre) * len(failed)))


def _pre_success_and_failed_steps(episode_id: np.ndarray, success: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Steps before the first success of each episode that succeeds, and every step of the others
    (episodes are contiguous runs of ``episode_id``)."""
    bounds = np.concatenate([[0], np.flatnonzero(np.diff(episode_id) != 0) + 1, [len(episode_id)]])
    pre, failed = [np.zeros(0, np.int64)], [np.zeros(0, np.int64)]
    for begin, end in zip(bounds[:-1], bounds[1:]):
        hits = np.flatnonzero(success[begin:end])
        if len(hits):
            pre.append(np.arange(begin, begin + hits[0]))
        else:
            failed.append(np.arange(begin, end))
    return np.concatenate(pre), np.concatenate(failed)


def with_success_separation(metrics: dict, normalised: np.ndarray, episode_id: np.ndarray, success: np.ndarray) -> dict:
    """``metrics`` (:func:`reward_metrics`'s) with :func:`success_separation` added: of the ensemble's mean
    reward (what IQL's ``ensemble_mean`` trains on: the mean's scale does not change the ranks), and in
    each per-seed entry of that seed's row of ``normalised (S, N)``."""
    per_seed = [{**entry, "success_separation": success_separation(row, episode_id, success)}
                for entry, row in zip(metrics["per_seed"], normalised, strict=True)]
    return {**metrics, "success_separation": success_separation(normalised.mean(axis=0), episode_id, success),
            "per_seed": per_seed}
