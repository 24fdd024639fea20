"""The typed, validated view of params.yaml.

params.yaml is the single source of every knob. :func:`load_config` validates it once, before any
work starts, and raises one :class:`ConfigError` that names each bad key, its value and what is
allowed. Unknown keys are errors: a typo must never be silently ignored. The schema documents and
checks (types, ranges, descriptions) but supplies no value: every key is required, so the values
live in one place, the params files (profiles/quick.yaml in full, other profiles as deltas on it,
see pipeline/profiles.py), and a missing key is an error that names it.
"""

from __future__ import annotations

import itertools
import re
from pathlib import Path
from typing import Annotated, Any, Callable, Literal, get_args, get_origin

import yaml
from pydantic import AfterValidator, BaseModel, Field, ValidationError, create_model, field_validator, model_validator

from pipeline.labels import registry as label_registry  # light: pydantic only, its builders are strings
from pipeline.schema import Section

DEFAULT_PARAMS = Path("params.yaml")


class ConfigError(ValueError):
    """params.yaml is invalid; the message names the key, the value and what is allowed."""



def _check_task(task: str) -> str:
    """A task of a registered suite (pipeline/suites): Meta-World v3, Robomimic (``lift-mh``, ...)."""
    from pipeline.suites import check_task

    return check_task(task)  # UnknownTaskError is a ValueError: pydantic reports it at the key


class SourceConfig(Section):
    """Source preference dataset: M trajectories of length H, half expert, half random."""

    num_trajectories: int = Field(ge=2, le=1024, description="M: trajectories per source task")
    segment_length: int = Field(ge=2, le=500, description="H: steps per trajectory")
    expert_fraction: float = Field(ge=0.0, le=1.0, description="share of scripted-expert trajectories")


class ScriptedTargetConfig(Section):
    """The scripted mixed-quality collector (the IPL recipe): the expert under graded corruption.

    A level is a probability of replacing the expert's action by a uniform random one, held for
    ``random_hold`` steps so the arm really drifts off (Gaussian noise alone barely hurts: the
    expert still succeeds on 95-100% of episodes with std 1.0).
    """

    random_action_probs: tuple[float, ...] = Field(min_length=1)
    episodes_per_level: int = Field(ge=1, le=100000)
    random_episodes: int = Field(ge=0, le=100000, description="episodes of a uniform random policy")
    random_hold: int = Field(ge=1, le=500, description="steps a random action is held")
    action_noise_std: float = Field(ge=0.0, le=10.0, description="Gaussian noise on expert actions")

    @field_validator("random_action_probs")
    @classmethod
    def _probabilities(cls, probs: tuple[float, ...]) -> tuple[float, ...]:
        bad = [p for p in probs if not 0.0 <= p <= 1.0]
        if bad:
            raise ValueError(f"every level must be a probability in [0, 1], got {bad}")
        return probs


class PebbleBudget(Section):
    """Env steps and scripted labels of one PEBBLE run (the paper's per-task budgets, App. C.2)."""

    steps: int = Field(ge=100, le=10_000_000, description="environment steps of the run")
    max_feedback: int = Field(ge=1, le=1_000_000, description="scripted labels queried in total")
    reward_batch: int = Field(ge=1, le=100_000, description="pairs queried per feedback session")


class PebbleConfig(Section):
    """PEBBLE (Lee et al. 2021, BPref's Meta-World settings): SAC on a learned reward from scripted
    preferences. The store's candidate segments are the queried ones (2 per label), so
    ``target.num_segments`` applies to the scripted collector only."""

    budget: PebbleBudget
    budgets: dict[str, PebbleBudget] = Field(description="per-task overrides of budget")
    seed_steps: int = Field(ge=1, le=1_000_000, description="uniform-random steps before any update")
    unsup_steps: int = Field(ge=0, le=10_000_000, description="state-entropy pre-training steps")
    num_interact: int = Field(ge=1, le=10_000_000, description="env steps between feedback sessions")
    sampling: Literal["disagreement", "uniform"] = Field(description="query selection")
    large_batch: int = Field(ge=1, le=1000, description="disagreement: candidates = large_batch x reward_batch")
    query_window: int = Field(ge=1, le=100_000, description="queries come from the last N episodes")
    ensemble_size: int = Field(ge=1, le=32, description="reward MLPs")
    reward_hidden_dim: int = Field(ge=1, le=4096)
    reward_hidden_depth: int = Field(ge=1, le=16)
    reward_lr: float = Field(gt=0.0, le=1.0)
    reward_train_batch: int = Field(ge=1, le=65536, description="pairs per reward gradient step")
    reward_epochs: int = Field(ge=1, le=10_000, description="passes over the feedback per session")
    reward_stop_accuracy: float = Field(gt=0.0, le=1.0, description="stop a session's training above this")
    reset_updates: int = Field(ge=0, le=100_000, description="SAC updates right after the critic reset")
    knn_k: int = Field(ge=1, le=100, description="k of the k-NN state-entropy reward")
    eval_every: int = Field(ge=1, le=10_000_000, description="env steps between evaluations")
    eval_episodes: int = Field(ge=1, le=1000, description="deterministic-policy episodes per evaluation")
    checkpoint_every: int = Field(ge=1, le=10_000_000, description="env steps between checkpoints")
    cpu_threads: int = Field(ge=0, le=1024, description="torch threads on CPU; 0 = torch's default. Small "
                             "nets on a shared CPU run ~10x slower with 2 spinning threads than with 1")

    def budget_for(self, task: str) -> PebbleBudget:
        return self.budgets.get(task, self.budget)

    @model_validator(mode="after")
    def _labels_reachable(self) -> "PebbleConfig":
        for name, b in {"budget": self.budget, **{f"budgets.{k}": v for k, v in self.budgets.items()}}.items():
            if b.steps <= self.seed_steps + self.unsup_steps:
                raise ValueError(f"{name}.steps={b.steps} leaves no step after seed_steps + unsup_steps")
        for task in self.budgets:
            _check_task(task)
        return self


class SACConfig(Section):
    """Soft actor-critic (BPref's Meta-World settings): tanh-Gaussian actor, twin critics with
    target networks, learned temperature."""

    hidden_dim: int = Field(ge=1, le=8192)
    hidden_depth: int = Field(ge=1, le=16)
    actor_lr: float = Field(gt=0.0, le=1.0)
    critic_lr: float = Field(gt=0.0, le=1.0)
    alpha_lr: float = Field(gt=0.0, le=1.0)
    init_temperature: float = Field(gt=0.0, le=100.0)
    learnable_temperature: bool
    batch_size: int = Field(ge=1, le=65536)
    discount: float = Field(ge=0.0, le=1.0)
    tau: float = Field(gt=0.0, le=1.0, description="Polyak rate of the target critics")
    critic_target_update_every: int = Field(ge=1, le=10_000)
    actor_update_every: int = Field(ge=1, le=10_000)
    log_std_min: float = Field(ge=-20.0, le=0.0)
    log_std_max: float = Field(ge=0.0, le=20.0)


class CurriculumTargetConfig(Section):
    """The cheap stand-in for a PEBBLE buffer (pipeline/collect/curriculum.py): random episodes, then
    the expert whose competence (1 - random-action probability) grows linearly over the run, with
    segments queried PEBBLE-style from the recent episodes."""

    random_episodes: int = Field(ge=0, le=100_000, description="uniform-random episodes first (PEBBLE's seed steps)")
    episodes: int = Field(ge=1, le=100_000, description="episodes of the growing policy")
    start_competence: float = Field(ge=0.0, le=1.0)
    final_competence: float = Field(ge=0.0, le=1.0)
    ramp_fraction: float = Field(gt=0.0, le=1.0, description="share of the episodes over which competence ramps up; the rest plateau")
    random_hold: int = Field(ge=1, le=500, description="steps a random action is held")
    action_noise_std: float = Field(ge=0.0, le=10.0, description="Gaussian noise on expert actions")
    query_every: int = Field(ge=1, le=100_000, description="episodes between feedback sessions")
    query_window: int = Field(ge=1, le=100_000, description="a session queries the last N episodes")

    def session_ends(self) -> list[int]:
        """Episode index at which each feedback session runs (it queries the episodes before it)."""
        first = self.random_episodes + self.query_every
        return list(range(first, self.random_episodes + self.episodes + 1, self.query_every)) or [
            self.random_episodes + self.episodes]


class TargetConfig(Section):
    """Target offline dataset and its candidate segment set."""

    collector: Literal["scripted", "curriculum", "pebble"]
    episode_length: int = Field(ge=10, le=500)
    segment_length: int = Field(ge=2, le=500, description="H of the candidate segments")
    num_segments: int = Field(ge=2, le=10_000_000, description="candidate segments drawn for labelling")
    scripted: ScriptedTargetConfig
    curriculum: CurriculumTargetConfig
    pebble: PebbleConfig

    @model_validator(mode="after")
    def _segments_fit(self) -> "TargetConfig":
        if self.segment_length > self.episode_length:
            raise ValueError(
                f"segment_length={self.segment_length} exceeds episode_length={self.episode_length}"
            )
        s = self.scripted  # Meta-World episodes never end early: every one has episode_length steps
        episodes = len(s.random_action_probs) * s.episodes_per_level + s.random_episodes
        windows = episodes * (self.episode_length - self.segment_length + 1)
        if self.collector == "curriculum":
            self._curriculum_sessions_fit()
        if self.collector == "scripted" and self.num_segments > windows:
            raise ValueError(f"num_segments={self.num_segments} exceeds the {windows} distinct {self.segment_length}-step "
                             f"windows of the scripted dataset ({episodes} episodes of {self.episode_length} steps); "
                             "lower it or collect more episodes")
        return self

    def _curriculum_sessions_fit(self) -> None:
        """Each feedback session draws its segments without repeats from the last query_window episodes."""
        c = self.curriculum
        sessions = len(c.session_ends())
        per_session = -(-self.num_segments // (2 * sessions)) * 2
        episodes = min(c.query_window, c.session_ends()[0])  # the first session sees the fewest episodes
        windows = episodes * (self.episode_length - self.segment_length + 1)
        if per_session > windows:
            raise ValueError(f"num_segments={self.num_segments} needs {per_session} segments per session ({sessions} "
                             f"sessions), but the first session's {episodes} episodes hold {windows} distinct "
                             f"{self.segment_length}-step windows; lower it or raise curriculum.query_window/query_every "
                             "(or curriculum.episodes when it is below query_every: then one session, at the end)")


class RobomimicConfig(Section):
    """Robomimic tasks on robosuite 1.5 (``<lift|can|square>-<mh|ph>`` in sources/targets; issue 7).

    ``scripted_mh`` generates an MH-like dataset with scripted operators (2 per level, written to
    ``data/robomimic/<task>.hdf5`` in Robomimic's layout, then converted); ``robomimic_hdf5``
    imports a real ``low_dim.hdf5`` from ``hdf5_paths[<lift|can|square>]``. ``oracle`` is the
    scripted teacher that defines the store's rewards (pipeline/collect/robomimic_hdf5.py).
    """

    collector: Literal["scripted_mh", "robomimic_hdf5"]
    horizons: dict[Literal["lift", "can", "square"], int] = Field(
        description="max steps of a demonstration / evaluation episode, for each of lift, can and square")
    demos_per_operator: int = Field(ge=1, le=100_000, description="Robomimic MH: 50 per operator, 6 operators")
    levels: tuple[Literal["better", "okay", "worse"], ...] = Field(min_length=1)
    linger: int = Field(ge=0, le=1000, description="steps a demo goes on after the first success")
    oracle: Literal["proficiency", "dense_progress", "sparse"] = Field(
        description="teacher: higher level first, then dense progress | dense progress | sparse success")
    segment_length: int = Field(ge=2, le=1000, description="H of source trajectories and target segments (paper: 100)")
    num_segments: int = Field(ge=2, le=10_000_000, description="candidate target segments drawn for labelling")
    hdf5_paths: dict[Literal["lift", "can", "square"], str] = Field(
        description="robomimic_hdf5: low_dim.hdf5 per task, e.g. {can: /data/can/mh/low_dim.hdf5}")
    filter_key: str | None = Field(description="robomimic_hdf5: only demos of mask/<filter_key>, e.g. train")
    source_best: int = Field(ge=0, le=1000, description="source: the best demos by the oracle (paper: 2)")
    source_random: int = Field(ge=0, le=1000, description="source: uniform-random trajectories (paper: 2)")

    @model_validator(mode="after")
    def _source_has_pairs(self) -> "RobomimicConfig":
        if self.source_best + self.source_random < 2:
            raise ValueError("source_best + source_random must be at least 2 (pairs need two trajectories)")
        if set(self.horizons) != {"lift", "can", "square"}:
            raise ValueError(f"horizons must give lift, can and square, got {sorted(self.horizons)}")
        if any(h < self.segment_length for h in self.horizons.values()):
            raise ValueError(f"every horizon must be >= segment_length={self.segment_length}, got {self.horizons}")
        return self


class PTConfig(Section):
    """Preference Transformer: architecture and training (paper Table 3; Kim et al. 2023).

    RPT and PT+Semi share this architecture and schedule; they add the ``rpt`` / ``semi`` groups.
    """

    embed_dim: int = Field(ge=8, le=4096, description="token embedding (paper: 256)")
    num_layers: int = Field(ge=1, le=24, description="causal GPT blocks")
    num_heads: int = Field(ge=1, le=64, description="heads of the causal blocks")
    pref_attn_dim: int = Field(ge=1, le=4096, description="query/key size of the preference attention layer")
    dropout: float = Field(ge=0.0, lt=1.0, description="embedding, attention and residual dropout")
    batch_size: int = Field(ge=1, le=65536, description="labelled pairs per step")
    epochs: int = Field(ge=1, le=1_000_000, description="passes over the training pairs")
    lr: float = Field(gt=0.0, le=1.0, description="AdamW peak learning rate")
    weight_decay: float = Field(ge=0.0, le=1.0)
    betas: tuple[float, float]
    warmup_fraction: float = Field(ge=0.0, lt=1.0, description="share of steps of linear warm-up before the cosine decay")
    holdout_fraction: float = Field(gt=0.0, lt=1.0, description="labels held out: held-out metrics (and the checkpoint under best_heldout)")
    checkpoint: Literal["final", "best_heldout"] = Field(
        description="the checkpoint kept: the last epoch's, or the one with the lowest held-out CE")
    eval_every: int = Field(ge=1, le=100000, description="epochs between held-out evaluations")
    relabel_batch: int = Field(ge=1, le=1_000_000, description="windows per relabelling forward pass")
    threads: int = Field(ge=0, le=256, description="torch CPU threads (0 = all); 1 is faster on a shared CPU")

    @field_validator("betas")
    @classmethod
    def _adam_betas(cls, betas: tuple[float, float]) -> tuple[float, float]:
        if not all(0.0 <= b < 1.0 for b in betas):
            raise ValueError("AdamW's betas are decay rates: each must be in [0, 1)")
        return betas

    @model_validator(mode="after")
    def _heads_divide(self) -> "PTConfig":
        if self.embed_dim % self.num_heads or self.embed_dim % 2:
            raise ValueError(f"embed_dim={self.embed_dim} must be even and divisible by num_heads={self.num_heads}")
        return self


class RPTConfig(Section):
    """Robust PT (paper Eq. 7-10): Gaussian per-step rewards, sampled-reward CE and an entropy floor."""

    lambda_: float = Field(alias="lambda", ge=0.0, le=1000.0, description="weight of the sampled-reward CE")
    alpha: float = Field(ge=0.0, le=1000.0, description="weight of the entropy floor")
    eta: float = Field(ge=-1.0e6, le=1.0e6, description="entropy margin (nats)")
    samples: int = Field(ge=1, le=1000, description="K reparameterised reward samples per pair")
    entropy_reduction: Literal["sum", "mean"] = Field(
        description="sum: joint entropy of the segment's per-step Gaussians; mean: per-step entropy"
    )
    aggregate: Literal["sum", "mean"] = Field(description="segment score: sum (Bradley-Terry, Eq. 1) or mean of per-step rewards")
    min_log_var: float = Field(ge=-30.0, le=0.0, description="soft lower bound of the log-variance")
    max_log_var: float = Field(ge=0.0, le=30.0, description="soft upper bound of the log-variance")


class SemiConfig(Section):
    """PT+Semi (SURF): pseudo-labels for unlabelled target pairs the model is confident about."""

    tau: float = Field(gt=0.5, lt=1.0, description="confidence threshold of a pseudo-label")
    lambda_semi: float = Field(ge=0.0, le=1000.0, description="weight of the pseudo-label CE")
    unlabeled_batch: int = Field(ge=1, le=65536, description="unlabelled pairs drawn per step")


def _positive_widths(widths: tuple[int, ...]) -> tuple[int, ...]:
    bad = [w for w in widths if w < 1]
    if bad:
        raise ValueError(f"every layer width must be at least 1, got {bad}")
    return widths


Widths = Annotated[tuple[int, ...], Field(min_length=1), AfterValidator(_positive_widths)]  # the hidden layers of an MLP


class IQLSuiteOverride(Section):
    """IQL settings that differ for one benchmark suite (paper Table 4: Robomimic uses beta 0.5 and
    actor dropout 0.1); a key left null keeps the shared value."""

    temperature: float | None = Field(ge=0.0, le=1000.0, description="beta of the advantage weights")
    dropout: float | None = Field(ge=0.0, lt=1.0, description="actor dropout")


class IQLConfig(Section):
    """Implicit Q-learning (Kostrikov et al. 2022) with the paper's Table 4 settings; every seed of
    a run trains in one batched model (pipeline/rl/iql.py). The shared values are Meta-World's;
    ``robomimic`` overrides some of them when the target is a Robomimic task (:meth:`for_task`)."""

    hidden: Widths = Field(description="actor, critic and value MLP widths")
    learning_rate: float = Field(gt=0.0, le=1.0, description="Adam, all three networks")
    actor_schedule: Literal["cosine", "constant"] = Field(description="IQL decays the actor's rate to 0 over `steps`")
    discount: float = Field(ge=0.0, le=1.0)
    expectile: float = Field(gt=0.0, lt=1.0, description="tau of the value's expectile regression")
    temperature: float = Field(ge=0.0, le=1000.0, description="beta of the advantage weights (3.0 Meta-World, 0.5 Robomimic)")
    max_weight: float = Field(gt=0.0, le=1e6, description="exp-advantage weights are clipped here (as IQL)")
    dropout: float = Field(ge=0.0, lt=1.0, description="actor dropout (0 Meta-World, 0.1 Robomimic)")
    tau: float = Field(gt=0.0, le=1.0, description="Polyak rate of the target critics")
    steps: int = Field(ge=1, le=100_000_000, description="gradient steps")
    batch_size: int = Field(ge=1, le=65536, description="transitions per seed per step")
    eval_interval: int = Field(ge=1, le=100_000_000, description="steps between learning-curve evaluations")
    normalise_ground_truth: bool = Field(description="scale true rewards by episode_length / (max return - min return), as IQL")
    reward_models: Literal["per_seed", "ensemble_mean"] = Field(description="per_seed: IQL seed s trains on reward model "
                                                                 "s; ensemble_mean: every seed on the mean of the run's models")
    reward_cap_quantile: float | None = Field(gt=0.0, le=1.0, description="clip each seed's per-step rewards (relabelled or "
                                              "true) at this quantile of its steps before the return-range scaling; null = no cap")
    threads: int = Field(ge=0, le=256, description="torch CPU threads; 0 = torch's default. 1 avoids OpenMP spin-waits on a shared CPU (measured 20x faster on 2 busy cores)")
    compile: bool = Field(description="torch.compile the update step (inductor; CUDA graphs on CUDA); false = eager, no compile time")
    matmul_dtype: Literal["float32", "bfloat16", "auto"] = Field(
        description="dtype of the networks' matrix products but the output layer's (mixed precision); parameters, optimiser "
                    "and losses stay float32. auto: bfloat16 where the device runs it natively (CUDA with bfloat16, a CPU "
                    "with AVX512-BF16 or AMX), float32 elsewhere, where emulated bfloat16 runs ~20x slower")
    robomimic: IQLSuiteOverride = Field(description="applied for Robomimic targets (paper: 0.5, 0.1)")

    def for_task(self, task: str) -> "IQLConfig":
        """The settings IQL uses on ``task``: the shared ones, with its suite's overrides applied."""
        from pipeline.suites import suite_for

        changes = suite_for(task).iql_overrides(self)
        return self.model_copy(update=changes) if changes else self


class IPLConfig(Section):
    """Inverse Preference Learning (Hejna and Sadigh 2023), IQL variant (pipeline/rl/ipl.py): no
    reward model; r = Q(s, a) - gamma V(s') is fit to the label pairs (Bradley-Terry) with a
    chi-squared penalty on r. Paper values: the IPL repo's configs/metaworld/ipl_iql.yaml."""

    hidden: Widths = Field(description="actor, critic and value MLP widths")
    learning_rate: float = Field(gt=0.0, le=1.0, description="Adam, all three networks")
    actor_schedule: Literal["cosine", "constant"] = Field(description="IPL keeps the actor's rate constant")
    discount: float = Field(ge=0.0, le=1.0)
    expectile: float = Field(gt=0.0, lt=1.0, description="tau of the value's expectile regression")
    temperature: float = Field(ge=0.0, le=1000.0, description="1 / beta of the advantage weights (IPL: beta 0.3333)")
    max_weight: float = Field(gt=0.0, le=1e6, description="exp-advantage weights are clipped here (IPL clip_score)")
    dropout: float = Field(ge=0.0, lt=1.0, description="actor dropout")
    tau: float = Field(gt=0.0, le=1.0, description="Polyak rate of the target critics")
    chi2_coeff: float = Field(ge=0.0, le=1e6, description="weight of the chi-squared penalty mean(r^2)")
    chi2_replay_weight: float = Field(ge=0.0, le=1.0, description="share of the chi-squared term on offline (vs segment) transitions")
    value_replay_weight: float = Field(ge=0.0, le=1.0, description="share of the value loss on offline transitions")
    policy_replay_weight: float = Field(ge=0.0, le=1.0, description="share of the actor loss on offline transitions")
    steps: int = Field(ge=1, le=100_000_000, description="gradient steps")
    batch_size: int = Field(ge=1, le=65536, description="offline transitions per seed per step")
    feedback_batch_size: int = Field(ge=1, le=65536, description="label pairs per seed per step")
    segment_subsample: int = Field(ge=2, le=1000, description="random crop of each segment (steps; capped at the segment length)")
    eval_interval: int = Field(ge=1, le=100_000_000, description="steps between learning-curve evaluations")
    threads: int = Field(ge=0, le=256, description="torch CPU threads; 0 = torch's default")

    def iql_view(self) -> IQLConfig:
        """The IQL settings of the same networks: what the checkpoint records, so `load_policy` rebuilds it."""
        shared = {k: getattr(self, k) for k in IQLConfig.model_fields if k in type(self).model_fields}
        # IPL trains on neither the ground truth nor reward models and has no per-suite overrides: record all as off
        return IQLConfig(**shared, normalise_ground_truth=False, reward_models="per_seed",
                         reward_cap_quantile=None, compile=False,  # IPL's own step is eager
                         matmul_dtype="float32",  # IPL's networks keep float32 products
                         robomimic=IQLSuiteOverride(temperature=None, dropout=None))


class EvalConfig(Section):
    """Deterministic-policy evaluation on seeded environments (pipeline/evaluate.py)."""

    episodes: int = Field(ge=1, le=100_000, description="final-evaluation episodes per seed")
    curve_episodes: int = Field(ge=1, le=100_000, description="episodes per seed at each learning-curve point")
    num_envs: int = Field(ge=1, le=1024, description="environments stepped together (batched inference)")
    workers: int = Field(ge=1, le=256, description="processes that step those environments (1 = in this process); "
                         "results do not depend on it")
    episode_length: int = Field(ge=1, le=500, description="steps per evaluation episode")
    env_seed: int = Field(ge=0, le=2**31 - 1, description="episode k runs on env seed env_seed + k")


class VideoConfig(Section):
    """Off-screen rollout videos of the final policy (pipeline/video.py)."""

    enabled: bool = Field(description="false in tests and CI")
    episodes: int = Field(ge=1, le=100)
    seed_index: int = Field(ge=0, le=1000, description="which seed of the run (index into its seeds)")
    frame_every: int = Field(ge=1, le=100, description="render every Nth step")
    size: int = Field(ge=16, le=2048, description="frame width = height in pixels")
    camera: str = Field(min_length=1, description="Meta-World camera name")
    robomimic_camera: str = Field(min_length=1, description="robosuite camera name for Robomimic tasks")
    fps: int = Field(ge=1, le=120)
    format: Literal["gif", "mp4"] = Field(description="mp4 needs imageio-ffmpeg")
    backend: Literal["auto", "osmesa", "egl"] = Field(description="MUJOCO_GL; auto = egl with CUDA, else osmesa")


CostName = Literal["euclidean", "cosine"]
LabelMethod = Literal[label_registry.names()]  # the registered methods, in registry order


class CPAConfig(Section):
    """Cross-task Preference Alignment (pipeline/labels/cpa.py) and the target pairs all label methods share.

    Pairs: K-means over the target's candidate segments (flattened (obs, action) of H steps), then
    each step draws ``batch_size / clusters`` segments from every cluster and labels all pairs
    j < j' of the batch. Solver: entropic Gromov-Wasserstein (the paper's Algorithm 1, POT's PGD
    scheme) on intra-task costs divided by their max, with log-domain Sinkhorn; a plan that is
    non-finite or misses a marginal by more than ``marginal_tol`` is rejected and its batch redrawn.
    One setting for every pair (nothing here is tuned per pair).
    """

    clusters: int = Field(ge=2, le=64, description="K-means clusters over the target segments (paper: 2)")
    batch_size: int = Field(ge=2, le=256, description="N: target segments per GW problem (paper: 4)")
    kmeans_restarts: int = Field(ge=1, le=1000, description="K-means n_init")
    normalise: Literal["standard", "none"] = Field(
        description="none: raw (obs, action) as the paper's Algorithm 1 | standard: z-score every channel")
    cost: CostName = Field(description="distance between flattened segments (paper: euclidean)")
    epsilon: float = Field(gt=0.0, le=10.0, description="entropic regularisation (costs are scaled to [0, 1])")
    max_iter: int = Field(ge=1, le=100_000, description="outer GW iterations")
    tol: float = Field(gt=0.0, le=1.0, description="outer stop: Frobenius change of the plan")
    sinkhorn_max_iter: int = Field(ge=10, le=1_000_000)
    sinkhorn_tol: float = Field(gt=0.0, le=1.0, description="relative row-marginal violation")
    marginal_tol: float = Field(gt=0.0, le=1.0, description="reject plans whose marginals are off by more (relative)")
    threshold: float = Field(ge=0.0, le=1.0, description="binarise the min-max normalised score here")
    max_failure_fraction: float = Field(ge=0.0, le=1.0, description="give up when more problems fail than this")

    @model_validator(mode="after")
    def _batch_splits(self) -> "CPAConfig":
        if self.batch_size % self.clusters:
            raise ValueError(f"batch_size={self.batch_size} must be a multiple of clusters={self.clusters}")
        return self




class _LabelsBase(Section):
    """labels@<source>-<target>-<method>: label sets on target segment pairs, and their accuracy.
    Each registered method adds its params group ``labels.<name>`` (see :data:`LabelsConfig`)."""

    methods: tuple[LabelMethod, ...] = Field(min_length=1, description="a DVC matrix axis")
    num_labels: int = Field(ge=1, le=10_000_000, description="labels per set (paper: 100, 500 or 1000)")
    num_labels_by_target: dict[str, int] = Field(description="per-target override of num_labels")

    @model_validator(mode="after")
    def _few_shot_matches_mixed(self) -> "LabelsConfig":
        # the baseline must see exactly the oracle pairs of the mixed set it is compared with
        if "few_shot_oracle" in self.methods and self.few_shot_oracle.oracle_labels != self.mixed.oracle_labels:
            raise ValueError(f"few_shot_oracle.oracle_labels={self.few_shot_oracle.oracle_labels} must equal "
                             f"mixed.oracle_labels={self.mixed.oracle_labels} (the same oracle pairs)")
        return self

    @field_validator("num_labels_by_target")
    @classmethod
    def _known_targets(cls, counts: dict[str, int]) -> dict[str, int]:
        for task, count in counts.items():
            _check_task(task)
            if not isinstance(count, int) or count < 1:
                raise ValueError(f"{task}: label count must be a positive integer, got {count!r}")
        return counts

    def count_for(self, target: str) -> int:
        return self.num_labels_by_target.get(target, self.num_labels)


# one required params group per registered method, its model declared beside the method's entry
LabelsConfig = create_model("LabelsConfig", __base__=_LabelsBase, __module__=__name__,
                            **{m.name: (m.params, Field(description=m.summary)) for m in label_registry.METHODS.values()})


class ControlConfig(Section):
    """The label-free control run of every target: IQL on a constant (zero) reward."""

    seeds: int = Field(ge=1, le=64, description="seeds seed..seed+seeds-1, trained batched")


class ColumnConfig(Section):
    """One column of the results table (paper Table 1: PT, PT+Sim, PT+CPA, RPT+CPA, IPL, ...): a label
    set, a reward model and a policy learner, trained on every (source, target) pair of the params."""

    labels: str = Field(description="label method (one of `labels.methods`)")
    reward: str = Field(pattern=r"^[a-z][a-z0-9_]*$", description="reward model trained on the labels (a kind of pipeline/reward/registry.py, "
                        "checked by the validate stage; none: IPL's implicit reward)")
    policy: Literal["iql", "ipl"] = Field(description="iql on the reward model's rewards | ipl straight from the labels")
    seeds: int = Field(ge=1, le=64, description="seeds seed..seed+seeds-1, trained batched")

    @model_validator(mode="after")
    def _ipl_has_no_reward_model(self) -> "ColumnConfig":
        if (self.policy == "ipl") != (self.reward == "none"):
            raise ValueError(f"policy={self.policy!r} with reward={self.reward!r}: IPL runs take reward 'none', IQL runs a reward model")
        return self

    def run_name(self, source: str, target: str) -> str:
        """``<source>-<target>-<labels>-<reward>`` (IPL: ``-ipl``): names the cell's stages' outputs."""
        return f"{source}-{target}-{self.labels}-{self.reward if self.policy == 'iql' else 'ipl'}"


class RunConfig(ColumnConfig):
    """One cell of the results table: a column's method on one (source, target) pair."""

    source: str = Field(description="source task (one of `sources`)")
    target: str = Field(description="target task (one of `targets`)")


def cross_suite(source: str, target: str) -> bool:
    """Tasks of different suites (Meta-World, Robomimic) share no action space: no label method (so no
    cell) spans them."""
    from pipeline.suites import cross_suite as different_suites

    return different_suites(source, target)


def column_cells(columns: tuple[ColumnConfig, ...], sources: tuple[str, ...], targets: tuple[str, ...]) -> dict[str, RunConfig]:
    """Run name -> cell, for every column on every same-suite pair of ``sources`` x ``targets``; the
    order of dvc.yaml's matrix (its cross-suite members only write "not applicable" records)."""
    return {column.run_name(s, t): RunConfig(source=s, target=t, **column.model_dump())
            for s in sources for t in targets if not cross_suite(s, t) for column in columns}


class RBMConfig(Section):
    """Gaussian-Bernoulli RBM of the reconstruction-error measure (Ammar et al. 2014), trained by CD-k."""

    hidden: int = Field(ge=1, le=4096, description="binary hidden units")
    cd_k: int = Field(ge=1, le=100, description="Gibbs steps of contrastive divergence")
    steps: int = Field(ge=1, le=1_000_000, description="gradient steps")
    batch_size: int = Field(ge=1, le=100_000)
    lr: float = Field(gt=0.0, le=1.0, description="Adam learning rate")


class VAEConfig(Section):
    """Per-task VAE of the latent-distance measure: MLP encoder/decoder, Gaussian latent."""

    latent_dim: int = Field(ge=1, le=1024)
    hidden: int = Field(ge=1, le=4096, description="width of the one hidden layer of encoder and decoder")
    steps: int = Field(ge=1, le=1_000_000, description="gradient steps")
    batch_size: int = Field(ge=1, le=100_000)
    lr: float = Field(gt=0.0, le=1.0, description="Adam learning rate")
    beta: float = Field(ge=0.0, le=100.0, description="weight of the KL term")


class TaskSimilarityConfig(Section):
    """Task-similarity measures between a source and a target (paper Appendix F.1)."""

    max_transitions: int = Field(ge=10, le=10_000_000, description="transitions subsampled per task")
    holdout_fraction: float = Field(gt=0.0, lt=1.0, description="source transitions held out from the RBM for the JSD")
    std_floor: float = Field(gt=0.0, le=10.0, description="floor on per-channel stds when standardising")
    jsd_bins: int = Field(ge=2, le=10_000, description="shared histogram bins of log reconstruction errors")
    rbm: RBMConfig
    vae: VAEConfig
    threads: int = Field(ge=0, le=256, description="torch CPU threads (0 = all)")


class Config(Section):
    """Everything in params.yaml."""

    profile: Literal["quick", "paper"]
    seed: int = Field(ge=0, le=2**31 - 1)
    device: Literal["auto", "cpu", "cuda"]
    sources: tuple[str, ...] = Field(min_length=1, description="source tasks (a DVC matrix axis)")
    targets: tuple[str, ...] = Field(min_length=1, description="target tasks (a DVC matrix axis)")
    source: SourceConfig
    target: TargetConfig
    robomimic: RobomimicConfig
    cpa: CPAConfig
    labels: LabelsConfig
    sac: SACConfig
    pt: PTConfig
    rpt: RPTConfig
    pt_semi: SemiConfig
    iql: IQLConfig
    ipl: IPLConfig
    eval: EvalConfig
    video: VideoConfig
    control: ControlConfig
    task_similarity: TaskSimilarityConfig
    # the results table: every column on every same-suite pair of sources x targets (DVC matrix
    # axes), plus extra cells by name (DVC foreach axes; the studies use these)
    columns: tuple[ColumnConfig, ...] = Field(description="IQL columns (a reward model's rewards): {labels, reward, policy: iql, seeds}")
    ipl_columns: tuple[ColumnConfig, ...] = Field(description="IPL columns (straight from the labels): {labels, reward: none, policy: ipl, seeds}")
    runs: dict[str, RunConfig] = Field(description="extra IQL cells by name: {source, target, labels, reward, policy: iql, seeds}")
    ipl_runs: dict[str, RunConfig] = Field(description="extra IPL cells by name: {source, target, labels, reward: none, policy: ipl, seeds}")

    @field_validator("runs", "ipl_runs")
    @classmethod
    def _run_names(cls, runs: dict[str, RunConfig]) -> dict[str, RunConfig]:
        bad = [name for name in runs if not re.fullmatch(r"[a-z0-9][a-z0-9_.-]*", name)]
        if bad:
            raise ValueError(f"run names must be lowercase letters, digits, '-', '_' or '.': {bad}")
        return runs

    @model_validator(mode="after")
    def _cells_refer_to_known_things(self) -> "Config":
        groups = (("columns", dict(enumerate(self.columns)), "iql"), ("ipl_columns", dict(enumerate(self.ipl_columns)), "ipl"),
                  ("runs", self.runs, "iql"), ("ipl_runs", self.ipl_runs, "ipl"))
        for group, entries, policy in groups:
            seen: dict[tuple, str] = {}
            for key, entry in entries.items():
                where = f"{group}.{key}"
                if entry.policy != policy:
                    raise ValueError(f"{where}.policy = {entry.policy!r}: {group} holds {policy} runs only")
                checks = [("labels", entry.labels, self.labels.methods)]
                if isinstance(entry, RunConfig):
                    checks += [("source", entry.source, self.sources), ("target", entry.target, self.targets)]
                for field, value, allowed in checks:
                    if value not in allowed:
                        raise ValueError(f"{where}.{field} = {value!r} is not one of {list(allowed)}")
                if isinstance(entry, RunConfig) and cross_suite(entry.source, entry.target):
                    from pipeline.suites import suite_titles

                    raise ValueError(f"{where}: {entry.source} -> {entry.target} crosses suites "
                                     f"({suite_titles(entry.source, entry.target)}): no label method applies")
                method = (entry.labels, entry.reward)
                if group.endswith("columns") and method in seen:
                    raise ValueError(f"{where} repeats {seen[method]}: labels {entry.labels!r}, reward {entry.reward!r}")
                seen[method] = where
        owner: dict[str, str] = {}
        for group, cells in (("columns", column_cells(self.columns, self.sources, self.targets)),
                             ("ipl_columns", column_cells(self.ipl_columns, self.sources, self.targets)),
                             ("runs", self.runs), ("ipl_runs", self.ipl_runs)):
            for name in cells:
                if name in owner:  # one name, one set of stage outputs (data/rewards/<name>, reports/eval/<name>.json, ...)
                    raise ValueError(f"{group}: run {name!r} is also a cell of {owner[name]}; remove one of them")
                owner[name] = group
        return self

    def cells(self) -> dict[str, RunConfig]:
        """Every cell of the results table by run name: the columns' (same-suite pairs only), then the extra runs."""
        return {**column_cells(self.columns, self.sources, self.targets),
                **column_cells(self.ipl_columns, self.sources, self.targets), **self.runs, **self.ipl_runs}

    @field_validator("sources", "targets")
    @classmethod
    def _known_tasks(cls, tasks: tuple[str, ...]) -> tuple[str, ...]:
        for task in tasks:
            _check_task(task)
        if len(set(tasks)) != len(tasks):
            raise ValueError(f"task list has duplicates: {list(tasks)}")
        return tasks

    @model_validator(mode="after")
    def _label_counts_fit(self) -> "Config":
        stray = sorted(set(self.labels.num_labels_by_target) - set(self.targets))
        if stray:
            raise ValueError(f"labels.num_labels_by_target.{stray[0]}: {stray[0]} is not one of targets {list(self.targets)}")
        counts = {"labels.num_labels": self.labels.num_labels,
                  **{f"labels.num_labels_by_target.{t}": n for t, n in self.labels.num_labels_by_target.items()}}
        if "few_shot_oracle" in self.labels.methods:
            counts["labels.few_shot_oracle.oracle_labels"] = self.labels.few_shot_oracle.oracle_labels
        fraction = self.pt.holdout_fraction
        for key, count in counts.items():
            if count - heldout_pairs(count, fraction) < 1:
                enough = next(n for n in itertools.count(2) if n - heldout_pairs(n, fraction) >= 1)
                raise ValueError(f"{key} = {count} leaves no pair to train a reward model on after holding out "
                                 f"pt.holdout_fraction = {fraction} of them: need at least {enough}")
        used = {f"labels.num_labels_by_target.{t}" if t in self.labels.num_labels_by_target else "labels.num_labels":
                self.labels.count_for(t) for t in self.targets}
        for method in self.labels.methods:  # mixed, few_shot_oracle: the oracle labels are drawn from the set
            oracle = getattr(getattr(self.labels, method), "oracle_labels", None)
            for key, count in used.items():
                if oracle is not None and oracle > count:
                    raise ValueError(f"labels.{method}.oracle_labels = {oracle} exceeds {key} = {count}, the labels of the set")
        return self

    @model_validator(mode="after")
    def _rollouts_hold_a_segment(self) -> "Config":
        length = self.target.segment_length
        for method in self.labels.methods:  # random_prior, cpa_rank: anchor segments are cut from the random rollouts
            rollout = getattr(getattr(self.labels, method), "rollout_length", None)
            if rollout is not None and rollout < length:
                raise ValueError(f"labels.{method}.rollout_length = {rollout} is shorter than target.segment_length = "
                                 f"{length}: its random rollouts must hold a whole segment")
        return self


def report_column_clashes(cfg: Config, column_for: Callable[[str, str, str], str]) -> list[str]:
    """``<key>: <why>`` of every table column that renders to an earlier one's report column name
    (pipeline/report.py keys its cells on (pair, column name): one would silently hide the other).
    ``column_for`` is pipeline.report.column_for, passed in: it reads the reward registry, which the
    schema must not import (see pipeline/runners/validate.py), so the validate stage runs this check."""
    seen: dict[str, str] = {}
    bad = []
    for group, columns in (("columns", cfg.columns), ("ipl_columns", cfg.ipl_columns)):
        for i, c in enumerate(columns):
            name = column_for(c.labels, c.reward, c.policy)
            if name in seen:
                bad.append(f"{group}.{i}: labels {c.labels!r}, reward {c.reward!r} gives the report column {name!r}, "
                           f"as {seen[name]} does; drop one of them")
            seen.setdefault(name, f"{group}.{i}")
    return bad


def _format_errors(err: ValidationError, origin: str) -> str:
    items = err.errors()
    missing = [".".join(str(p) for p in item["loc"]) for item in items if item["type"] == "missing"]
    invalid = [item for item in items if item["type"] != "missing"]
    counts = [f"{len(missing)} missing key(s)"] * bool(missing) + [f"{len(invalid)} invalid value(s)"] * bool(invalid)
    hint = " (the schema has no defaults; profiles/quick.yaml sets every key)" if missing else ""
    lines = [f"{origin}: {', '.join(counts)}{hint}"]
    lines += [f"  {key}: missing" for key in missing]  # one line per key, all of them
    for item in invalid:
        key = ".".join(str(p) for p in item["loc"]) or "<top level>"
        if item["type"] == "extra_forbidden":
            parent = _section_at(item["loc"][:-1])
            allowed = (", ".join(f.alias or name for name, f in parent.model_fields.items()) or "none") if parent else "?"
            lines.append(f"  {key}: unknown key (allowed here: {allowed})")
            continue
        if not item["loc"] or isinstance(item.get("input"), dict):  # a cross-field check: it names the keys itself
            lines.append(f"  {key + ': ' if item['loc'] else ''}{item['msg'].removeprefix('Value error, ')}")
            continue
        lines.append(f"  {key} = {item.get('input')!r}: {item['msg'].removeprefix('Value error, ')}")
    return "\n".join(lines)


def _section_at(loc: tuple) -> type[BaseModel] | None:
    """The model class that a location path points into, for 'allowed keys' hints: a path steps into
    a section by its YAML key (alias or name), into a tuple, list or dict by index or key."""
    node: Any = Config
    for part in loc:
        if isinstance(node, type) and issubclass(node, BaseModel):
            node = next((f.annotation for name, f in node.model_fields.items() if (f.alias or name) == part), None)
        elif get_origin(node) in (tuple, list, dict):  # tuple[X, ...], list[X], dict[K, X]: X
            node = get_args(node)[-1 if get_origin(node) is dict else 0]
        else:
            return None
    return node if isinstance(node, type) and issubclass(node, BaseModel) else None


def _tuples(value: Any) -> Any:
    """YAML gives lists; the frozen models hold tuples."""
    if isinstance(value, dict):
        return {k: _tuples(v) for k, v in value.items()}
    if isinstance(value, list):
        return tuple(_tuples(v) for v in value)
    return value


def parse_config(data: dict[str, Any], origin: str = "params") -> Config:
    """Validate a params mapping; raise :class:`ConfigError` naming every bad key."""
    if not isinstance(data, dict):
        raise ConfigError(f"{origin}: expected a mapping at the top level, got {type(data).__name__}")
    try:
        return Config.model_validate(_tuples(data))
    except ValidationError as err:
        raise ConfigError(_format_errors(err, origin)) from None


def load_params(path: Path | str = DEFAULT_PARAMS) -> dict[str, Any]:
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: params file not found (run from the repository root)")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise ConfigError(f"{path}: not valid YAML: {err}") from None
    return {} if data is None else data  # an empty file: every key is reported missing


def load_config(path: Path | str = DEFAULT_PARAMS) -> Config:
    """Read and validate params.yaml."""
    return parse_config(load_params(path), origin=str(path))


def to_params(section: BaseModel) -> dict[str, Any]:
    """Plain-JSON view of a section, recorded as provenance in every artifact."""
    return section.model_dump(mode="json")


def heldout_pairs(num_pairs: int, holdout_fraction: float) -> int:
    """Labelled pairs the reward model holds out (pipeline.reward.train.split_pairs): at least one."""
    return max(1, int(round(holdout_fraction * num_pairs)))


def resolve_device(device: str) -> str:
    """``auto`` means CUDA when present; everything also runs on CPU."""
    if device != "auto":
        return device
    import torch

    return "cuda" if torch.cuda.is_available() else "cpu"
