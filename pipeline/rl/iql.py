"""Implicit Q-learning (Kostrikov et al. 2022), all seeds of a run trained as one batched model.

Follows the reference implementation (and PT's copy of it): expectile regression of V on the
target critics' min Q, advantage-weighted regression of a Gaussian actor with tanh-squashed mean
and state-independent log-std (weights ``exp(beta * A)`` clipped at ``max_weight``), twin critics
regressed on ``r + gamma * V(s')``, Polyak-averaged target critics, a cosine-decayed actor rate.
Update order per step as there: value, actor, critic, target (CORL's ``_update_v``, ``_update_policy``,
``_update_q`` and a target update, whose losses are the pure functions of :mod:`pipeline.rl.updates`;
IPL reuses all but the critic's).

Seed ``s`` owns its initialisation, dropout and minibatch streams, and the batched losses are sums
of per-seed losses, so seed ``s`` of a batched run equals seed ``s`` trained alone up to
floating-point reassociation (tests/test_iql.py).

The update step is one function of tensors, with no host sync: gradients by ``torch.func``, Adam as
tensor ops with its step count on the device (:class:`BatchedAdam`), dropout masks drawn before the
step. ``cfg.compile`` runs it through ``torch.compile`` as one graph: inductor on CPU, CUDA graphs
(``mode="reduce-overhead"``) on CUDA; compiled and eager agree to float tolerance
(tests/test_iql_compile.py).
"""

from __future__ import annotations

import copy
import math
import warnings
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
import torch
from torch import nn
from torch.func import functional_call, grad_and_value
from tqdm import tqdm

from pipeline.config import IQLConfig
from pipeline.rl.nets import EnsembleMLP, native_bfloat16, repeat_members, resolve_matmul_dtype, seed_generators
from pipeline.rl.updates import advantage_weights, awr_actor_loss, expectile_loss, polyak_update, q_loss, td_target
from pipeline.scaling import return_range_scale

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0  # IQL's policy bounds
INIT_SALT, DROPOUT_SALT, BATCH_SALT = 11, 23, 37
INDEX_CHUNK = 256  # minibatch indices drawn and sent to the device this many steps at a time
Reduction = Callable[[torch.Tensor], torch.Tensor]  # per-transition terms (S, T) -> per-seed losses (S,)


@dataclass
class OfflineData:
    """Transitions ``(s, a, r, s')`` on one device; rewards per seed ``(S, N)``."""

    observations: torch.Tensor  # (N, d)
    actions: torch.Tensor  # (N, a)
    next_observations: torch.Tensor  # (N, d)
    masks: torch.Tensor  # (N,) 0 where the episode terminated (never on Meta-World)
    rewards: torch.Tensor  # (S, N)

    def __len__(self) -> int:
        return len(self.actions)


def transition_index(episode_id: np.ndarray) -> np.ndarray:
    """Steps whose successor is stored in the same episode (the last step of each has none)."""
    return np.flatnonzero(episode_id[:-1] == episode_id[1:])


def ground_truth_rewards(rewards: np.ndarray, episode_id: np.ndarray, normalise: bool) -> np.ndarray:
    """The task's rewards, scaled as IQL does: ``episode_length / (max return - min return)``."""
    rewards = rewards.astype(np.float32)
    if not normalise:
        return rewards
    return (rewards * np.float64(return_range_scale(rewards, episode_id))).astype(np.float32)  # as relabelling


def offline_data(arrays: dict[str, np.ndarray], rewards: np.ndarray, device: str) -> OfflineData:
    """Build transitions from a target store's arrays and per-seed rewards ``(S, N)`` over its steps."""
    if rewards.ndim != 2 or rewards.shape[1] != len(arrays["actions"]):
        raise ValueError(f"rewards must have shape (seeds, {len(arrays['actions'])}), got {rewards.shape}")
    idx = transition_index(arrays["episode_id"])
    as_tensor = lambda a: torch.as_tensor(np.ascontiguousarray(a), dtype=torch.float32, device=device)  # noqa: E731
    return OfflineData(
        observations=as_tensor(arrays["observations"][idx]),
        actions=as_tensor(arrays["actions"][idx]),
        next_observations=as_tensor(arrays["observations"][idx + 1]),
        masks=as_tensor(1.0 - arrays["terminals"][idx].astype(np.float32)),
        rewards=as_tensor(rewards[:, idx]),
    )


def actor_rate_factor(cfg: IQLConfig, step: np.ndarray) -> np.ndarray:
    """IQL's cosine decay of the actor's learning rate from 1 to 0 over ``cfg.steps``, after ``step`` updates."""
    return 0.5 * (1 + np.cos(np.pi * np.minimum(step, cfg.steps) / cfg.steps))


BIAS_HORIZON = 20_000  # past this many updates Adam's bias corrections (1 - 0.999^t) are 1 in float32


class BatchedAdam:
    """``torch.optim.Adam`` (no weight decay) over a model's few batched tensors, with its update
    count on the device, so that a compiled step holds the whole optimiser with no host sync and a
    CUDA graph replays it. ``rate_factor(updates done)`` scales ``lr`` (as LambdaLR does).

    Eager, the update is the kernel ``torch.optim.Adam(fused=True)`` runs; compiled, the same
    formula in tensor ops, which inductor fuses into one loop per tensor. The per-update scalars
    (rate, bias corrections) are looked up in a table: computed in the graph, inductor would inline
    their ``pow``/``cos`` into every vector iteration of those loops (measured 2x slower)."""

    def __init__(self, params: Sequence[torch.Tensor], lr: float, rate_factor: Callable[[np.ndarray], np.ndarray] | None = None,
                 horizon: int = 0, betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8):
        self.params = list(params)
        (self.beta1, self.beta2), self.eps = betas, eps
        device = self.params[0].device
        self.exp_avg = [torch.zeros_like(p) for p in self.params]
        self.exp_avg_sq = [torch.zeros_like(p) for p in self.params]
        self.count = torch.zeros((), device=device)  # updates done (a float tensor, as torch.optim's step)
        done = np.arange(max(horizon, BIAS_HORIZON) + 1)  # beyond the table: its last row (rate factor 0 past `horizon`)
        rate = lr * (rate_factor(done) if rate_factor else np.ones(len(done)))
        rows = np.stack([rate, 1 - self.beta1 ** (done + 1), np.sqrt(1 - self.beta2 ** (done + 1))], 1)
        self.schedule = torch.tensor(rows, dtype=torch.float32, device=device)  # (rate, 1 - b1^t, sqrt(1 - b2^t))

    def tensors(self) -> list[torch.Tensor]:
        """The tensors an update reads or writes besides the parameters and gradients."""
        return [*self.exp_avg, *self.exp_avg_sq, self.count, self.schedule]

    @torch.no_grad()
    def apply(self, grads: Sequence[torch.Tensor]) -> None:
        grads = list(grads)
        row = self.count.long().clamp(max=len(self.schedule) - 1).reshape(1)  # a gather, not a host int
        rate, bias1, bias2_sqrt = self.schedule.index_select(0, row)[0].unbind()
        self.count += 1
        if not torch.compiler.is_compiling():
            torch._fused_adam_(self.params, grads, self.exp_avg, self.exp_avg_sq, [], [self.count] * len(grads), lr=rate,
                               beta1=self.beta1, beta2=self.beta2, weight_decay=0.0, eps=self.eps, amsgrad=False, maximize=False)
            return
        torch._foreach_lerp_(self.exp_avg, grads, 1 - self.beta1)
        torch._foreach_mul_(self.exp_avg_sq, self.beta2)
        torch._foreach_addcmul_(self.exp_avg_sq, grads, grads, value=1 - self.beta2)
        denom = torch._foreach_div(torch._foreach_sqrt(self.exp_avg_sq), bias2_sqrt)
        torch._foreach_add_(denom, self.eps)
        steps = torch._foreach_div(self.exp_avg, denom)
        torch._foreach_mul_(steps, rate / bias1)
        torch._foreach_sub_(self.params, steps)


class BatchedIQL(nn.Module):
    """Actor, twin critics, target critics and value for ``len(seeds)`` independent seeds."""

    def __init__(self, cfg: IQLConfig, seeds: Sequence[int], obs_dim: int, action_dim: int, device: str = "cpu"):
        super().__init__()
        # cfg keeps the dtype actually run (auto resolved), so that a checkpoint rebuilds the same arithmetic
        cfg = cfg.model_copy(update={"matmul_dtype": resolve_matmul_dtype(cfg.matmul_dtype, device)})
        self.cfg, self.seeds, self.device = cfg, [int(s) for s in seeds], device
        n = len(self.seeds)
        dtype = None if cfg.matmul_dtype == "float32" else getattr(torch, cfg.matmul_dtype)  # None: plain float32
        if dtype is not None and not native_bfloat16(device):
            warnings.warn(f"iql.matmul_dtype: {cfg.matmul_dtype} on a {device} without native bfloat16 products "
                          "(AVX512-BF16 or AMX): they are emulated, ~20x slower than float32 on an AVX2 CPU; set "
                          "iql.matmul_dtype: auto or float32", stacklevel=2)
        self.actor = EnsembleMLP(n, 1, obs_dim, cfg.hidden, action_dim, cfg.dropout, compute_dtype=dtype)
        self.log_std = nn.Parameter(torch.zeros(n, 1, action_dim))
        self.critic = EnsembleMLP(n, 2, obs_dim + action_dim, cfg.hidden, 1, compute_dtype=dtype)
        self.value = EnsembleMLP(n, 1, obs_dim, cfg.hidden, 1, compute_dtype=dtype)
        init = seed_generators(self.seeds, INIT_SALT)  # CPU draws: identical on every device
        for net in (self.actor, self.critic, self.value):
            net.initialise(init)
        self.target_critic = copy.deepcopy(self.critic).requires_grad_(False)
        self.to(device)
        self._dropout = seed_generators(self.seeds, DROPOUT_SALT, device) if cfg.dropout > 0 else None
        schedule = None if cfg.actor_schedule == "constant" else (lambda done: actor_rate_factor(cfg, done))
        self.actor_opt = BatchedAdam([*self.actor.parameters(), self.log_std], cfg.learning_rate, schedule, cfg.steps)
        self.critic_opt = BatchedAdam(self.critic.parameters(), cfg.learning_rate)
        self.value_opt = BatchedAdam(self.value.parameters(), cfg.learning_rate)
        self._update_step = self._compile(self._update_step) if cfg.compile else self._update_step

    def _compile(self, step: Callable) -> Callable:
        """One graph for the whole step: inductor on CPU; on CUDA also CUDA graphs, over tensors whose
        address stays put (the parameters, the optimiser state)."""
        cuda = torch.device(self.device).type == "cuda"
        if cuda:
            for opt in (self.actor_opt, self.critic_opt, self.value_opt):
                for t in opt.tensors():
                    torch._dynamo.mark_static_address(t)
            return torch.compile(step, mode="reduce-overhead", fullgraph=True, dynamic=False)
        # a C++ wrapper around the kernels: one-seed steps ran up to ~8% faster than with the Python one
        return torch.compile(step, options={"cpp_wrapper": True}, fullgraph=True, dynamic=False)

    @property
    def num_seeds(self) -> int:
        return len(self.seeds)

    def select(self, members: Sequence[int]) -> "BatchedIQL":
        """A model of the given members (indices into ``seeds``) with their weights: how a model that
        trained several runs at once is split back into one model per run. Weights only: the part
        is for saving and acting, its optimisers start afresh."""
        obs_dim, action_dim = self.value.layers[0].in_features, self.actor.layers[-1].out_features
        part = BatchedIQL(self.cfg, [self.seeds[m] for m in members], obs_dim, action_dim, self.device)
        state = {}
        for key, tensor in self.state_dict().items():
            copies, rest = divmod(tensor.shape[0], self.num_seeds)  # 1 per seed, 2 for the twin critics
            if rest or not copies:
                raise ValueError(f"{key}: leading size {tensor.shape[0]} is no multiple of the {self.num_seeds} seeds")
            rows = torch.tensor([m * copies + c for m in members for c in range(copies)], device=tensor.device)
            state[key] = tensor.index_select(0, rows)
        part.load_state_dict(state)
        return part

    def _min_target_q(self, obs_act: torch.Tensor) -> torch.Tensor:
        """The target critics' min over the twins ``(S, T)`` of ``obs_act`` already repeated per twin."""
        return self.target_critic(obs_act).view(self.num_seeds, 2, -1).min(dim=1).values

    def update(self, data: OfflineData, idx: torch.Tensor) -> dict[str, torch.Tensor]:
        """One gradient step on the transitions ``idx (S, B)`` of ``data`` (seed ``s`` on row ``s``);
        returns per-seed losses ``(S,)``, valid until the next call (a CUDA graph reuses its memory)."""
        masks = self.actor.dropout_masks(idx.shape[1], self._dropout) if self._dropout else None
        if self.cfg.compile and idx.is_cuda:
            for t in (data.observations, data.actions, data.rewards, data.masks, data.next_observations):
                torch._dynamo.mark_static_address(t)  # the dataset stays put: no copy into the graph's inputs
            torch.compiler.cudagraph_mark_step_begin()
        return self._update_step(data.observations, data.actions, data.rewards, data.masks, data.next_observations, idx, masks)

    @torch.no_grad()  # torch.func.grad still differentiates; no autograd graph around the step
    def _update_step(self, observations, actions, rewards, masks, next_observations, idx, dropout_masks) -> dict[str, torch.Tensor]:
        """Batching around the shared updates, in IQL's order: value, actor, critic, target."""
        cfg, batch = self.cfg, idx.shape[1]
        # the minibatch gathers inside the step: compiled, they fuse into their consumers
        obs, act, mask, next_obs = observations[idx], actions[idx], masks[idx], next_observations[idx]
        rew = rewards.gather(1, idx)
        obs_act = repeat_members(torch.cat([obs, act], -1), 2)
        target_q = self._min_target_q(obs_act)  # (S, B)
        value_loss = self._update_v(obs, target_q, minibatch_mean)
        # the updated value, on s and s' in one pass
        value, next_value = self.value(torch.cat([obs, next_obs], 1)).squeeze(-1).split(batch, dim=1)
        adv_weight = advantage_weights(target_q, value, cfg.temperature, cfg.max_weight)
        target = td_target(rew, mask, next_value, cfg.discount)
        actor_loss = self._update_policy(obs, act, adv_weight, dropout_masks, minibatch_mean)
        critic_loss = self._update_q(obs_act, target)
        self._update_target()
        # the weights' spread says whether IQL has left behaviour cloning (all weights ~1) yet
        return {"value_loss": value_loss, "actor_loss": actor_loss, "critic_loss": critic_loss, "adv_weight": adv_weight.mean(1),
                "adv_weight_std": adv_weight.std(1), "adv_weight_clipped": (adv_weight >= cfg.max_weight).float().mean(1)}

    # CORL's shape, shared with IPL: one update per network, each differentiating (by torch.func) a
    # per-seed loss summed over seeds (its gradient is every seed's own) and stepping that network's
    # optimiser; returns the per-seed losses (S,). ``reduce`` maps per-transition terms (S, T) to
    # those losses: IQL's minibatch mean, IPL's mix of segment and offline transitions.
    def _update_v(self, obs: torch.Tensor, target_q: torch.Tensor, reduce: Reduction) -> torch.Tensor:
        """Expectile regression of V(s) on the target critics' min Q(s, a) (IQL Eq. 5)."""
        grads, (_, loss) = grad_and_value(self._value_loss, has_aux=True)(self._params(self.value), obs, target_q, reduce)
        self.value_opt.apply(list(grads.values()))
        return loss

    def _update_policy(self, obs: torch.Tensor, act: torch.Tensor, adv_weight: torch.Tensor, dropout_masks, reduce: Reduction) -> torch.Tensor:
        """Advantage-weighted regression of the actor on the dataset's actions (IQL Eq. 7)."""
        (grads, log_std_grad), (_, loss) = grad_and_value(self._actor_loss, argnums=(0, 1), has_aux=True)(
            self._params(self.actor), self.log_std, obs, act, adv_weight, dropout_masks, reduce)
        self.actor_opt.apply([*grads.values(), log_std_grad])
        return loss

    def _update_q(self, obs_act: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """Twin critics regressed on the TD target (IQL Eq. 6); IPL's critic has a loss of its own."""
        grads, (_, loss) = grad_and_value(self._critic_loss, has_aux=True)(self._params(self.critic), obs_act, target)
        self.critic_opt.apply(list(grads.values()))
        return loss

    def _update_target(self) -> None:
        polyak_update(self.target_critic.parameters(), self.critic.parameters(), self.cfg.tau)

    # Each loss returns (sum over seeds, per-seed losses (S,)).
    def _value_loss(self, params, obs, target_q, reduce: Reduction):
        value = functional_call(self.value, params, (obs,)).squeeze(-1)
        return _summed(reduce(expectile_loss(target_q - value, self.cfg.expectile)))

    def _actor_loss(self, params, log_std, obs, act, adv_weight, dropout_masks, reduce: Reduction):
        mean = torch.tanh(functional_call(self.actor, params, (obs, dropout_masks)))
        return _summed(reduce(awr_actor_loss(adv_weight, gaussian_log_prob(mean, log_std, act))))

    def _critic_loss(self, params, obs_act, target):
        q = functional_call(self.critic, params, (obs_act,)).view(self.num_seeds, 2, -1)
        return _summed(q_loss(q, target))

    @staticmethod
    def _params(net: nn.Module) -> dict[str, torch.Tensor]:
        return dict(net.named_parameters())

    @torch.no_grad()
    def act(self, obs: torch.Tensor) -> torch.Tensor:
        """Deterministic actions ``(S, M, a)`` for observations ``(S, M, d)`` (the Gaussian's mean)."""
        return torch.tanh(self.actor(obs))


def gaussian_log_prob(mean: torch.Tensor, log_std: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
    """``log N(act; mean, exp(log_std))`` summed over action dimensions, log-std clamped to IQL's bounds."""
    log_std = log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)
    return (-0.5 * ((act - mean) * torch.exp(-log_std)).square() - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)


def minibatch_mean(per_transition: torch.Tensor) -> torch.Tensor:
    """IQL's reduction of per-transition terms ``(S, B)`` to per-seed losses ``(S,)``."""
    return per_transition.mean(dim=1)


def _summed(per_seed: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    return per_seed.sum(), per_seed.detach()


class SeedBatcher:
    """Minibatch indices ``(S, B)``, each seed from its own stream."""

    def __init__(self, seeds: Sequence[int], size: int, batch: int):
        self.rngs = [np.random.default_rng([int(s), BATCH_SALT]) for s in seeds]
        self.size, self.batch = size, batch

    def __call__(self) -> np.ndarray:
        return np.stack([rng.integers(0, self.size, self.batch) for rng in self.rngs])

    def steps(self, count: int, device: str | torch.device) -> torch.Tensor:
        """The next ``count`` steps' indices ``(count, S, B)``, sent to ``device`` in one copy (one
        host sync per chunk, not per step); the same draws as ``count`` calls."""
        return torch.as_tensor(np.stack([self() for _ in range(count)]), device=device)


Evaluator = Callable[[BatchedIQL], np.ndarray]  # model -> success rate per seed (S,)


def train_iql(
    model: BatchedIQL,
    data: OfflineData,
    steps: int,
    eval_interval: int | None = None,
    evaluate: Evaluator | None = None,
    progress: bool = True,
) -> list[dict]:
    """Train for ``steps``; every ``eval_interval`` steps (and at the end) call ``evaluate`` and
    record a learning-curve row ``{"step", "success": [per seed], losses...}``."""
    if data.rewards.shape[0] != model.num_seeds:
        raise ValueError(f"rewards hold {data.rewards.shape[0]} seeds, the model trains {model.num_seeds}")
    batcher = SeedBatcher(model.seeds, len(data), model.cfg.batch_size)
    device = data.rewards.device
    curve: list[dict] = []
    bar = tqdm(range(1, steps + 1), desc=f"IQL x{model.num_seeds} seeds", unit="step", disable=not progress, mininterval=2)
    for step in bar:
        if (step - 1) % INDEX_CHUNK == 0:
            chunk = batcher.steps(min(INDEX_CHUNK, steps - step + 1), device)
        losses = model.update(data, chunk[(step - 1) % INDEX_CHUNK])
        if evaluate is not None and eval_interval and (step % eval_interval == 0 or step == steps):
            success = evaluate(model)
            curve.append({"step": step, "success": [float(x) for x in success], **{k: v.tolist() for k, v in losses.items()}})
            bar.set_postfix(success=f"{np.mean(success):.2f}")
    return curve

