"""A cheap stand-in for a PEBBLE run's replay and feedback buffers (the paper's target data).

PEBBLE's buffers (App. C of the paper) hold a whole learning run: uniform-random seed steps, then a
policy whose competence grows, with feedback segments queried every few episodes from the recent
episodes. This collector reproduces that structure without learning anything:

1. ``random_episodes`` episodes of a uniform random policy (PEBBLE's seed and exploration steps);
2. ``episodes`` episodes of the scripted expert whose action is replaced, with probability
   ``1 - competence(e)`` per decision, by a random action held ``random_hold`` steps; competence
   rises linearly from ``start_competence`` to ``final_competence`` over the first ``ramp_fraction``
   of the episodes and stays there;
3. every ``query_every`` episodes (from the first expert episode on) a feedback session draws
   ``2 * queries_per_session`` segment starts uniformly from the last ``query_window`` episodes
   (PEBBLE's uniform sampling), until ``target.num_segments`` segments are queried.

Quality is therefore graded, not bimodal: most candidate segments come from partly competent
episodes, as in a real feedback buffer.
"""

from __future__ import annotations

import numpy as np
from tqdm import tqdm

from pipeline.collect.rollout import Episode, corrupted_expert, episode_success, uniform_random_action, run_episode
from pipeline.collect.scripted import episodes_to_arrays, valid_segment_starts
from pipeline.envs import make_env
from pipeline.envs.metaworld import ENV_VERSION

RANDOM_LEVEL = -1


def competence_schedule(cfg) -> np.ndarray:
    """Competence of every expert episode, in collection order: a linear ramp over the first
    ``ramp_fraction`` of the episodes, then a plateau at ``final_competence`` (a PEBBLE run that has
    converged spends its last episodes near-expert)."""
    ramp = max(1, round(cfg.ramp_fraction * cfg.episodes))
    plateau = np.full(cfg.episodes - ramp, cfg.final_competence)
    return np.concatenate([np.linspace(cfg.start_competence, cfg.final_competence, ramp), plateau])


def collect_curriculum(task: str, target_cfg, seed: int) -> tuple[dict[str, np.ndarray], dict]:
    """Episodes of a growing policy plus PEBBLE-like queried segments (the target schema)."""
    cfg = target_cfg.curriculum
    env = make_env(task, seed, target_cfg.episode_length)  # the task's suite: Meta-World's or one built on it
    rng = np.random.default_rng(seed)
    competence = competence_schedule(cfg)
    plan = [RANDOM_LEVEL] * cfg.random_episodes + list(range(cfg.episodes))
    episodes: list[Episode] = []
    for index in tqdm(plan, desc=f"target {task} (curriculum)", unit="ep"):
        if index == RANDOM_LEVEL:
            policy = uniform_random_action
        else:
            policy = corrupted_expert(task, 1.0 - float(competence[index]), cfg.random_hold, cfg.action_noise_std)
        episodes.append(run_episode(env, policy, rng, target_cfg.episode_length))
    env.close()
    levels = np.array([RANDOM_LEVEL if i == RANDOM_LEVEL else i for i in plan], dtype=np.int64)
    arrays = episodes_to_arrays(episodes, levels)
    arrays["segment_start"] = query_segments(arrays["episode_id"], cfg, target_cfg, rng)
    attrs = {
        "task": task, "env": f"metaworld-{ENV_VERSION}-goal-hidden", "collector": "curriculum",
        "segment_length": target_cfg.segment_length, "obs_dim": env.obs_dim, "action_dim": env.action_dim,
        "seed": seed, "num_episodes": len(episodes), "levels": _phase_summary(episodes, plan, cfg.episodes),
    }
    return arrays, attrs


def query_segments(episode_id: np.ndarray, cfg, target_cfg, rng: np.random.Generator) -> np.ndarray:
    """Segment starts of the feedback sessions, in query order (pair p = segments 2p, 2p+1)."""
    sessions = cfg.session_ends()
    starts = valid_segment_starts(episode_id, target_cfg.segment_length)
    wanted = target_cfg.num_segments
    per_session = -(-wanted // (2 * len(sessions))) * 2
    queried: list[np.ndarray] = []
    for end in sessions:  # episodes [end - window, end) are the recent ones at this session
        recent = starts[(episode_id[starts] < end) & (episode_id[starts] >= end - cfg.query_window)]
        queried.append(rng.choice(recent, per_session, replace=False))  # enough: checked by the config
    return np.concatenate(queried)[:wanted].astype(np.int64)


def _phase_summary(episodes: list[Episode], plan: list[int], count: int) -> list[dict]:
    """Success and return of the random episodes and of each quarter of the growing run."""
    summary = []
    random = [e for e, i in zip(episodes, plan) if i == RANDOM_LEVEL]
    if random:
        summary.append(_summary("random", random))
    grown = [(i, e) for e, i in zip(episodes, plan) if i != RANDOM_LEVEL]
    for q in range(4):
        part = [e for i, e in grown if q * count <= 4 * i < (q + 1) * count]
        if part:
            summary.append(_summary(f"expert run, quarter {q + 1}", part))
    return summary


def _summary(policy: str, episodes: list[Episode]) -> dict:
    return {"policy": policy, "episodes": len(episodes),
            "success_rate": float(np.mean([episode_success(e) for e in episodes])),
            "mean_return": float(np.mean([e.rewards.sum() for e in episodes]))}
