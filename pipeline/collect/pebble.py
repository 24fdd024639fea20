"""PEBBLE target collection (Lee et al. 2021; reference rll-research/BPref): online
preference-based SAC with a scripted teacher, whose replay buffer is the target offline dataset
and whose feedback buffer is its candidate segment set.

Schedule of one run of ``steps`` env steps (BPref's ``train_PEBBLE.py``):

1. ``seed_steps`` uniform-random actions, no updates;
2. ``unsup_steps`` of SAC on the k-NN state-entropy reward (unsupervised pre-training);
3. at ``seed_steps + unsup_steps``: the first feedback session (uniform queries), the whole buffer
   relabelled with the learned reward, the critic reset, ``reset_updates`` SAC updates;
4. from then on one SAC update per env step on the learned reward, and every ``num_interact``
   steps a feedback session (disagreement or uniform queries) until ``max_feedback`` labels.

A feedback session queries ``reward_batch`` segment pairs from the last ``query_window`` episodes,
labels them with the scripted teacher (ground-truth segment return, 1 = second preferred),
measures the ensemble's accuracy on them *before* training on them (held-out accuracy), trains the
ensemble on all feedback so far and relabels the replay buffer.

The run checkpoints (agent, reward ensemble, buffer, feedback, every RNG state) at the first
episode boundary after every ``checkpoint_every`` steps into a hidden sibling of the output store,
so a killed run resumes there and reaches the same store as an uninterrupted one.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import torch
from tqdm import tqdm

from pipeline.collect.pebble_reward import RewardEnsemble, disagreement
from pipeline.collect.scripted import valid_segment_starts
from pipeline.config import Config, ConfigError, PebbleBudget, resolve_device, to_params
from pipeline.envs import make_env
from pipeline.envs.metaworld import ENV_VERSION, MetaWorldEnv
from pipeline.labels.teacher import pair_labels
from pipeline.rl.sac import SAC, Batch

EVAL_SEED_OFFSET = 1_000_003  # evaluation episodes come from their own env and generator
CHECKPOINT_FILE = "state.pt"


def checkpoint_dir(out_path: Path | str) -> Path:
    """``data/target/<task>.zarr`` -> ``data/target/.<task>.pebble-ckpt`` (outside the DVC out)."""
    out_path = Path(out_path)
    return out_path.parent / f".{out_path.name.removesuffix('.zarr')}.pebble-ckpt"


def remove_checkpoint(out_path: Path | str) -> None:
    shutil.rmtree(checkpoint_dir(out_path), ignore_errors=True)


class ReplayBuffer:
    """Every transition of the run; ``reward_hat`` is the learned reward SAC trains on."""

    FIELDS = ("obs", "next_obs", "actions", "rewards", "reward_hat", "success", "timeouts", "episode_id")

    def __init__(self, capacity: int, obs_dim: int, action_dim: int):
        self.obs = np.zeros((capacity, obs_dim), np.float32)
        self.next_obs = np.zeros((capacity, obs_dim), np.float32)
        self.actions = np.zeros((capacity, action_dim), np.float32)
        self.rewards = np.zeros(capacity, np.float32)  # ground truth, for the teacher and the store
        self.reward_hat = np.zeros(capacity, np.float32)
        self.success = np.zeros(capacity, bool)
        self.timeouts = np.zeros(capacity, bool)
        self.episode_id = np.zeros(capacity, np.int64)
        self.size = 0
        self.labelled = 0  # rows [0, labelled) carry a reward_hat from the current ensemble

    def add(self, obs, action, reward: float, success: bool, next_obs, timeout: bool, episode: int) -> None:
        i = self.size
        self.obs[i], self.actions[i], self.next_obs[i] = obs, action, next_obs
        self.rewards[i], self.success[i], self.timeouts[i], self.episode_id[i] = reward, success, timeout, episode
        self.size += 1

    def state_action(self, rows: np.ndarray | slice) -> np.ndarray:
        return np.concatenate([self.obs[rows], self.actions[rows]], axis=-1)

    def segments(self, starts: np.ndarray, length: int) -> np.ndarray:
        """``(n, length, d + a)`` state-action segments starting at ``starts``."""
        return self.state_action(starts[:, None] + np.arange(length))

    def segment_returns(self, starts: np.ndarray, length: int) -> np.ndarray:
        return self.rewards[starts[:, None] + np.arange(length)].sum(1)

    def relabel(self, model: RewardEnsemble, start: int = 0) -> None:
        self.reward_hat[start : self.size] = model.predict(self.state_action(slice(start, self.size)))
        self.labelled = self.size

    def state(self) -> dict[str, np.ndarray | int]:
        return {**{f: getattr(self, f)[: self.size].copy() for f in self.FIELDS}, "size": self.size, "labelled": self.labelled}

    def load(self, state: dict) -> None:
        self.size, self.labelled = int(state["size"]), int(state["labelled"])
        for f in self.FIELDS:
            getattr(self, f)[: self.size] = state[f]


@dataclass
class Feedback:
    """The feedback buffer: start rows of queried pairs and their scripted labels."""

    first: list[int] = field(default_factory=list)
    second: list[int] = field(default_factory=list)
    labels: list[float] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.labels)

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return np.array(self.first, np.int64), np.array(self.second, np.int64), np.array(self.labels, np.float32)


class RunningStd:
    """Running variance of the intrinsic reward (BPref normalises the k-NN distance by its std)."""

    def __init__(self) -> None:
        self.mean, self.var, self.count = 0.0, 1.0, 1e-4

    def update(self, x: torch.Tensor) -> None:
        batch_mean, batch_var, n = x.mean().item(), x.var(unbiased=False).item(), x.numel()
        delta, total = batch_mean - self.mean, self.count + n
        m2 = self.var * self.count + batch_var * n + delta**2 * self.count * n / total
        self.mean, self.var, self.count = self.mean + delta * n / total, m2 / total, total

    @property
    def std(self) -> float:
        return float(np.sqrt(self.var) + 1e-8)


def knn_distance(points: torch.Tensor, reference: torch.Tensor, k: int, chunk: int = 8192) -> torch.Tensor:
    """Distance of each point to its k-th nearest neighbour in ``reference`` (points belong to
    reference, so the k+1-th smallest distance skips the zero self-distance, as BPref)."""
    k = min(k + 1, len(reference))
    nearest = [torch.cdist(points, reference[i : i + chunk]).topk(min(k, len(reference[i : i + chunk])), dim=1, largest=False).values
               for i in range(0, len(reference), chunk)]
    return torch.cat(nearest, dim=1).topk(k, dim=1, largest=False).values[:, -1]


@dataclass
class Evaluation:
    success_rate: float
    mean_return: float


def evaluate_sac(agent: SAC, env: MetaWorldEnv, episodes: int) -> Evaluation:
    """Deterministic (mean-action) episodes; success = the task's flag at any step."""
    successes, returns = [], []
    for _ in range(episodes):
        obs, done, success, ret = env.reset(), False, False, 0.0
        while not done:
            step = env.step(agent.act(obs, sample=False))
            obs, done, success, ret = step.obs, step.truncated, success or step.success, ret + step.reward
        successes.append(success)
        returns.append(ret)
    return Evaluation(float(np.mean(successes)), float(np.mean(returns)))


class PebbleRun:
    """The whole state of one run: what a checkpoint saves and a resumed run restores."""

    def __init__(self, task: str, cfg: Config):
        self.task, self.cfg = task, cfg
        self.p, self.budget = cfg.target.pebble, cfg.target.pebble.budget_for(task)
        self.device = resolve_device(cfg.device)
        if self.device == "cpu" and self.p.cpu_threads:
            torch.set_num_threads(self.p.cpu_threads)
        self.length = cfg.target.segment_length
        if self.p.seed_steps + self.p.unsup_steps < self.length:
            raise ConfigError(f"target.pebble.seed_steps + unsup_steps = {self.p.seed_steps + self.p.unsup_steps} "
                              f"is shorter than one segment (target.segment_length = {self.length})")
        # the task's suite builds the envs (Meta-World's, or one built on its MetaWorldEnv)
        self.env = make_env(task, cfg.seed, cfg.target.episode_length)
        self.eval_env = make_env(task, cfg.seed + EVAL_SEED_OFFSET, cfg.target.episode_length)
        self.rng = np.random.default_rng(cfg.seed)
        torch.manual_seed(cfg.seed)
        obs_dim, action_dim = self.env.obs_dim, self.env.action_dim
        self.agent = SAC(obs_dim, action_dim, cfg.sac, self.device)
        self.reward = RewardEnsemble(obs_dim, action_dim, self.p, self.device)
        self.buffer = ReplayBuffer(self.budget.steps, obs_dim, action_dim)
        self.feedback = Feedback()
        self.entropy_stats = RunningStd()
        self.step = self.episode = 0
        self.next_eval, self.next_checkpoint = self.p.eval_every, self.p.checkpoint_every
        self.curve: list[dict] = []
        self.sessions: list[dict] = []
        self.success_rate = float("nan")

    # ------------------------------------------------------------------ schedule
    @property
    def pretrain_end(self) -> int:
        return self.p.seed_steps + self.p.unsup_steps

    def learn(self) -> None:
        """What happens after env step number ``self.step``."""
        if self.step == self.pretrain_end:
            self.feedback_session(uniform=True)
            self.agent.reset_critic()  # its values were fitted to the intrinsic reward
            for _ in range(self.p.reset_updates):
                self.agent.update(self.sample(self.cfg.sac.batch_size))
        elif self.step > self.pretrain_end:
            due = (self.step - self.pretrain_end) % self.p.num_interact == 0
            if due and len(self.feedback) < self.budget.max_feedback:
                self.feedback_session(uniform=self.p.sampling == "uniform")
            self.agent.update(self.sample(self.cfg.sac.batch_size))
        elif self.step > self.p.seed_steps:
            self.agent.update(self.entropy_batch(self.cfg.sac.batch_size))

    def sample(self, size: int) -> Batch:
        if self.buffer.labelled < self.buffer.size:  # rows added since the last relabelling
            self.buffer.relabel(self.reward, start=self.buffer.labelled)
        idx = self.rng.integers(0, self.buffer.size, size)
        return self._batch(idx, self.buffer.reward_hat[idx])

    def entropy_batch(self, size: int) -> Batch:
        """A batch whose reward is the normalised k-NN distance of its states to the whole buffer."""
        idx = self.rng.integers(0, self.buffer.size, size)
        obs = torch.as_tensor(self.buffer.obs[idx], device=self.agent.device)
        reference = torch.as_tensor(self.buffer.obs[: self.buffer.size], device=self.agent.device)
        distance = knn_distance(obs, reference, self.p.knn_k)
        self.entropy_stats.update(distance)
        return self._batch(idx, (distance / self.entropy_stats.std).cpu().numpy())

    def _batch(self, idx: np.ndarray, reward: np.ndarray) -> Batch:
        t = lambda x: torch.as_tensor(x, dtype=torch.float32, device=self.agent.device)  # noqa: E731
        b = self.buffer
        return Batch(t(b.obs[idx]), t(b.actions[idx]), t(reward).reshape(-1, 1), t(b.next_obs[idx]),
                     torch.ones(len(idx), 1, device=self.agent.device))  # Meta-World never terminates

    # ------------------------------------------------------------------ feedback
    def candidate_starts(self) -> np.ndarray:
        b = self.buffer
        starts = valid_segment_starts(b.episode_id[: b.size], self.length)
        starts = starts[b.episode_id[starts] > self.episode - self.p.query_window]
        if len(starts) == 0:  # excluded by the check in __init__
            raise RuntimeError(f"no {self.length}-step segment in the last {self.p.query_window} episodes at step {self.step}")
        return starts

    def query(self, count: int, uniform: bool) -> tuple[np.ndarray, np.ndarray]:
        starts = self.candidate_starts()
        if uniform:
            return self.rng.choice(starts, count), self.rng.choice(starts, count)
        first, second = self.rng.choice(starts, count * self.p.large_batch), self.rng.choice(starts, count * self.p.large_batch)
        prob = self.reward.prob_second(self.buffer.segments(first, self.length), self.buffer.segments(second, self.length))
        top = np.argsort(-disagreement(prob), kind="stable")[:count]
        return first[top], second[top]

    def feedback_session(self, uniform: bool) -> None:
        count = min(self.budget.reward_batch, self.budget.max_feedback - len(self.feedback))
        first, second = self.query(count, uniform)
        b, h = self.buffer, self.length
        labels = pair_labels(b.segment_returns(first, h), b.segment_returns(second, h))
        heldout = self.reward.accuracy(b.segments(first, h), b.segments(second, h), labels) if len(self.feedback) else float("nan")
        self.feedback.first += first.tolist()
        self.feedback.second += second.tolist()
        self.feedback.labels += labels.tolist()
        f1, f2, y = self.feedback.arrays()
        train_acc = self.reward.train_sessions(b.segments(f1, h), b.segments(f2, h), y, self.rng)
        b.relabel(self.reward)
        self.sessions.append({"step": self.step, "labels": len(self.feedback), "queried": count,
                              "heldout_accuracy": heldout, "train_accuracy": train_acc,
                              "sampling": "uniform" if uniform else self.p.sampling})

    # ------------------------------------------------------------------ bookkeeping
    def heldout_accuracy(self) -> float:
        """Latest held-out accuracy (nan before the second session)."""
        scores = [s["heldout_accuracy"] for s in self.sessions if not np.isnan(s["heldout_accuracy"])]
        return scores[-1] if scores else float("nan")

    def record_evaluation(self) -> None:
        result = evaluate_sac(self.agent, self.eval_env, self.p.eval_episodes)
        self.success_rate = result.success_rate
        self.curve.append({"step": self.step, "success_rate": result.success_rate, "eval_return": result.mean_return,
                           "labels": len(self.feedback), "reward_accuracy": self.heldout_accuracy()})

    def fingerprint(self) -> str:
        """The params a checkpoint belongs to: a different config never resumes from it."""
        return json.dumps({"task": self.task, "seed": self.cfg.seed, "target": to_params(self.cfg.target),
                           "sac": to_params(self.cfg.sac), "device": self.device}, sort_keys=True)

    def state(self) -> dict:
        return {
            "fingerprint": self.fingerprint(), "step": self.step, "episode": self.episode,
            "next_eval": self.next_eval, "next_checkpoint": self.next_checkpoint,
            "agent": self.agent.state_dict(), "reward": self.reward.state_dict(),
            "reward_opt": self.reward.optimizer.state_dict(), "buffer": self.buffer.state(),
            "feedback": vars(self.feedback), "entropy_stats": vars(self.entropy_stats),
            "curve": self.curve, "sessions": self.sessions, "success_rate": self.success_rate,
            "rng": self.rng.bit_generator.state, "torch_rng": torch.get_rng_state(),
            "cuda_rng": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else None,
            "env_rng": self.env.env.np_random.bit_generator.state,
            "eval_env_rng": self.eval_env.env.np_random.bit_generator.state,
        }

    def load(self, state: dict) -> None:
        self.step, self.episode = state["step"], state["episode"]
        self.next_eval, self.next_checkpoint = state["next_eval"], state["next_checkpoint"]
        self.agent.load_state_dict(state["agent"])
        self.reward.load_state_dict(state["reward"])
        self.reward.optimizer.load_state_dict(state["reward_opt"])
        self.buffer.load(state["buffer"])
        self.feedback = Feedback(**state["feedback"])
        vars(self.entropy_stats).update(state["entropy_stats"])
        self.curve, self.sessions, self.success_rate = state["curve"], state["sessions"], state["success_rate"]
        self.rng.bit_generator.state = state["rng"]
        torch.set_rng_state(state["torch_rng"])
        if state["cuda_rng"] is not None and torch.cuda.is_available():
            torch.cuda.set_rng_state_all(state["cuda_rng"])
        self.env.env.np_random.bit_generator.state = state["env_rng"]
        self.eval_env.env.np_random.bit_generator.state = state["eval_env_rng"]

    def save(self, directory: Path) -> None:
        """Atomic: a run killed while saving keeps the previous checkpoint."""
        directory.mkdir(parents=True, exist_ok=True)
        tmp = directory / f".{CHECKPOINT_FILE}.tmp"
        torch.save(self.state(), tmp)
        os.replace(tmp, directory / CHECKPOINT_FILE)

    def try_resume(self, directory: Path) -> bool:
        path = directory / CHECKPOINT_FILE
        if not path.is_file():
            return False
        state = torch.load(path, map_location=self.device, weights_only=False)  # our own file
        if state.get("fingerprint") != self.fingerprint():
            tqdm.write(f"{path}: checkpoint of different params, starting afresh")
            return False
        self.load(state)
        return True


def collect_pebble(
    task: str, cfg: Config, out_path: Path | str, on_checkpoint: Callable[[int], None] | None = None
) -> tuple[dict[str, np.ndarray], dict]:
    """Run PEBBLE on ``task`` and return the target store's arrays and attributes.

    ``on_checkpoint(step)`` is called after every checkpoint is written (the resume test raises
    from it to kill the run).
    """
    run = PebbleRun(task, cfg)
    ckpt = checkpoint_dir(out_path)
    resumed_from = run.step if run.try_resume(ckpt) else None
    if resumed_from is not None:
        tqdm.write(f"resumed {task} from the checkpoint at step {resumed_from} ({ckpt})")
    steps = run.budget.steps
    started, first_step = time.perf_counter(), run.step
    obs = run.env.reset()
    with tqdm(total=steps, initial=run.step, desc=f"target {task} (pebble)", unit="step", smoothing=0.05) as bar:
        while run.step < steps:
            random_phase = run.step < run.p.seed_steps
            action = run.rng.uniform(-1.0, 1.0, run.env.action_dim).astype(np.float32) if random_phase else run.agent.act(obs, sample=True)
            result = run.env.step(action)
            run.buffer.add(obs, np.clip(action, -1.0, 1.0), result.reward, result.success, result.obs, result.truncated, run.episode)
            obs, run.step = result.obs, run.step + 1
            run.learn()
            bar.update(1)
            if result.truncated:
                run.episode += 1
                _episode_boundary(run, ckpt, bar, on_checkpoint)
                obs = run.env.reset()
    if not run.curve or run.curve[-1]["step"] != run.step:
        run.record_evaluation()
    elapsed = time.perf_counter() - started
    tqdm.write(f"pebble {task}: {run.step - first_step} steps in {elapsed:.0f} s "
               f"({(run.step - first_step) / max(elapsed, 1e-9):.0f} steps/s, {run.agent.num_updates} SAC updates in all)")
    run.env.close()
    run.eval_env.close()
    return store_arrays(run), store_attrs(run)


def _episode_boundary(run: PebbleRun, ckpt: Path, bar: tqdm, on_checkpoint: Callable[[int], None] | None) -> None:
    """Evaluate and checkpoint between episodes (the env state is then just its RNG)."""
    if run.step >= run.next_eval:
        run.record_evaluation()
        while run.next_eval <= run.step:
            run.next_eval += run.p.eval_every
    bar.set_postfix(success=f"{run.success_rate:.2f}", labels=len(run.feedback), acc=f"{run.heldout_accuracy():.2f}")
    if run.step >= run.next_checkpoint and run.step < run.budget.steps:
        while run.next_checkpoint <= run.step:
            run.next_checkpoint += run.p.checkpoint_every
        run.save(ckpt)
        if on_checkpoint is not None:
            on_checkpoint(run.step)


def store_arrays(run: PebbleRun) -> dict[str, np.ndarray]:
    """The target schema: every transition, the queried segments (pair p = segments 2p, 2p+1)."""
    b, n = run.buffer, run.buffer.size
    first, second, labels = run.feedback.arrays()
    segment_start = np.empty(2 * len(labels), np.int64)
    segment_start[0::2], segment_start[1::2] = first, second
    return {
        "observations": b.obs[:n].copy(),
        "actions": b.actions[:n].copy(),
        "rewards": b.rewards[:n].copy(),
        "success": b.success[:n].copy(),
        "terminals": np.zeros(n, bool),  # Meta-World never terminates early
        "timeouts": b.timeouts[:n].copy(),
        "episode_id": b.episode_id[:n].copy(),
        "segment_start": segment_start,
        "query_first": np.arange(0, 2 * len(labels), 2, dtype=np.int64),
        "query_second": np.arange(1, 2 * len(labels), 2, dtype=np.int64),
        "query_label": labels,
    }


def store_attrs(run: PebbleRun) -> dict:
    heldout = [s["heldout_accuracy"] for s in run.sessions if not np.isnan(s["heldout_accuracy"])]
    budget: PebbleBudget = run.budget
    return {
        "task": run.task,
        "env": f"metaworld-{ENV_VERSION}-goal-hidden",
        "collector": "pebble",
        "segment_length": run.length,
        "obs_dim": run.env.obs_dim,
        "action_dim": run.env.action_dim,
        "seed": run.cfg.seed,
        "num_episodes": int(run.buffer.episode_id[: run.buffer.size].max()) + 1,
        "budget": to_params(budget),
        "labels": len(run.feedback),
        "sac_updates": run.agent.num_updates,
        "final_success_rate": run.success_rate,
        "mean_heldout_accuracy": float(np.mean(heldout)) if heldout else None,
        "feedback_sessions": [{k: (None if isinstance(v, float) and np.isnan(v) else v) for k, v in s.items()} for s in run.sessions],
        "learning_curve": [{k: (None if isinstance(v, float) and np.isnan(v) else v) for k, v in r.items()} for r in run.curve],
        "label_convention": "1 = second preferred, 0.5 = tie",
    }
