# PEARL pipeline parameters: the single source of every knob, validated by pipeline/config.py
# (unknown keys, bad values and missing keys are errors: the code has no defaults). This is the
# quick profile that finishes on a 2-core laptop, key for key as profiles/quick.yaml (`pearl profile
# quick` restores it); `pearl profile paper` merges the paper's differences (profiles/paper.yaml) in.
profile: quick
seed: 0
device: auto            # auto = CUDA when present, else CPU

# DVC matrix axes (flat lists of task names: Meta-World v3 and Robomimic)
sources: [faucet-close]
targets: [window-open]

source:                 # source@<task>: the paper's M=4 trajectories of H=50 steps
  num_trajectories: 4   # M
  segment_length: 50    # H
  expert_fraction: 0.5  # M/2 scripted expert, M/2 uniform random

target:                 # target@<task>
  collector: curriculum # curriculum (a cheap PEBBLE-buffer stand-in, graded quality) | scripted (bimodal mixture) | pebble (the paper's)
  episode_length: 500   # Meta-World episodes are 500 steps
  segment_length: 50    # H of the candidate segments
  num_segments: 500     # candidate segments drawn uniformly for labelling
  scripted:
    # expert with probability p per step of a random action held random_hold steps; measured on
    # window-open (8 episodes each): p=0 -> 100% success, 0.1 -> 88%, 0.2 -> 75%, random -> 0%
    random_action_probs: [0.0, 0.1, 0.2, 0.3]
    episodes_per_level: 5
    random_episodes: 5
    random_hold: 10
    action_noise_std: 0.1
  curriculum:           # collector: curriculum: a cheap stand-in for a PEBBLE run's buffers (issue 13)
    random_episodes: 4  # uniform-random episodes first (PEBBLE's seed steps)
    episodes: 236       # 4 + 236 episodes x 500 steps = 120k steps, the paper's PEBBLE budget on window-open / door-close
    start_competence: 0.0
    final_competence: 1.0 # 0.95 / 0.9: control 21.2 / 0.8% (seed-0 store), but on the seed-1 store ground truth
                        # 72.0 / 75.6% and PT 13.6 / 61.6%; 0.975: control 51.6 / 40.8% (stores 0 / 1) (README: how the data recipe was chosen)
    ramp_fraction: 0.8  # competence ramps over this share of the episodes, then plateaus at final_competence. Window-open,
                        # IQL 64 x 32000 (5 x 50): ground truth 98.0%, control 31.2%, PT 100%; 0.85 / 0.9 / 1.0: control
                        # 4.8% at 0.9 and 0% at 1.0, but PT (scripted labels) 9.6 / 92.0 / 0% (seed-0 stores). README
    random_hold: 10
    action_noise_std: 0.1
    query_every: 10     # a feedback session every 10 episodes, as PEBBLE at 120k steps
    query_window: 100   # draws from the last 100 episodes, as PEBBLE (100 of 240)
  pebble:               # collector: pebble (issue 3): PEBBLE (BPref's Meta-World settings) on a scripted teacher
    budget: {steps: 30000, max_feedback: 500, reward_batch: 100}   # laptop-sized; paper: 120k-400k steps
    budgets: {}         # per-task overrides of budget, e.g. {door-close: {steps: ..., max_feedback: ..., reward_batch: ...}}
    seed_steps: 1000    # uniform-random steps before any update
    unsup_steps: 9000   # SAC on the k-NN state-entropy reward, then the critic is reset
    num_interact: 5000  # env steps between feedback sessions
    sampling: disagreement  # disagreement (ensemble std over large_batch x reward_batch candidates) | uniform
    large_batch: 10
    query_window: 100   # queries come from the last 100 episodes (BPref's reward-model buffer)
    ensemble_size: 3
    reward_hidden_dim: 256
    reward_hidden_depth: 3
    reward_lr: 0.0003
    reward_train_batch: 128
    reward_epochs: 10   # passes over all feedback per session (stop early above 97% train accuracy)
    reward_stop_accuracy: 0.97
    reset_updates: 100  # SAC updates right after the critic reset
    knn_k: 5
    eval_every: 5000    # learning curve: reports/pebble/<task>.tsv
    eval_episodes: 10
    checkpoint_every: 5000  # data/target/.<task>.pebble-ckpt/, removed once the store is written
    cpu_threads: 1      # 1 thread: 2 spinning threads on a busy 2-core machine run ~10x slower

robomimic:              # Robomimic tasks (<lift|can|square>-<mh|ph> in sources/targets; issue 7). Off here: no Robomimic task listed
  collector: scripted_mh  # scripted_mh (generated MH-like demos, also written to data/robomimic/<task>.hdf5) | robomimic_hdf5 (real files)
  horizons: {lift: 400, can: 500, square: 800}   # max steps per demo/episode (Square's worse operators need ~700)
  demos_per_operator: 2 # Robomimic MH: 50 per operator, 2 operators per level
  levels: [better, okay, worse]
  linger: 5             # steps a demo goes on after the first success
  oracle: proficiency   # teacher: higher level wins, then dense progress | dense_progress | sparse
  segment_length: 100   # H (paper: 100)
  num_segments: 500
  hdf5_paths: {}        # robomimic_hdf5: {square: .../square/mh/low_dim.hdf5, can: ..., lift: ...}
  filter_key: null      # e.g. train: only demos of mask/<filter_key>
  source_best: 2        # source@square-mh: best 2 demos by the teacher + 2 random trajectories (paper)
  source_random: 2

sac:                    # SAC of the pebble collector: BPref's Meta-World settings
  hidden_dim: 256       # 3 x 256 actor and twin critics
  hidden_depth: 3
  actor_lr: 0.0003
  critic_lr: 0.0003
  alpha_lr: 0.0001
  init_temperature: 0.1
  learnable_temperature: true
  batch_size: 512
  discount: 0.99
  tau: 0.005            # Polyak rate of the target critics
  critic_target_update_every: 2
  actor_update_every: 1
  log_std_min: -5.0
  log_std_max: 2.0

cpa:                    # Cross-task Preference Alignment; also the pair sampling every label method shares
  clusters: 2           # K-means over the target's candidate segments (paper: 2)
  batch_size: 4         # N target segments per GW problem, N/clusters per cluster (paper: 4)
  kmeans_restarts: 10
  normalise: none       # raw (obs, action) Euclidean distances, as the paper's Algorithm 1; measured on the 8 Meta-World
                        # pairs (scripted targets), seeds 0/1: none 64.5/59.2% mean CPA acc vs standard (per-channel
                        # z-score) 52.1/54.7% (z-scoring inflates near-constant channels, so the experts stop being the
                        # tight source pair and GW's orientation is a coin flip). With none, drawer-open/sweep-into reach
                        # 74-85% but door-close comes out inverted (31-43%): its expert cluster is not the tighter one
  cost: euclidean       # euclidean | cosine, between flattened (obs, action) segments
  epsilon: 0.05         # entropic GW regularisation; C_s and C_t are divided by their max first
  max_iter: 200         # outer GW iterations
  tol: 1.0e-9           # outer stop (Frobenius change of the plan)
  sinkhorn_max_iter: 2000
  sinkhorn_tol: 1.0e-6  # log-domain Sinkhorn stop (relative marginal violation)
  marginal_tol: 1.0e-3  # plans off their marginals by more (relative) are rejected and redrawn
  threshold: 0.5        # binarise min-max normalised scores here
  max_failure_fraction: 0.5

labels:                 # labels@<source>-<target>-<method>
  methods: [scripted, similarity, cpa, cpa_fused, random_prior, cpa_rank]   # DVC matrix axis (also: noisy, mixed, few_shot_oracle, proximity_prior)
  num_labels: 100       # labels per set
  num_labels_by_target: {}
  scripted: {}          # the oracle: ground-truth segment returns, 1 = second preferred, ties 0.5
  similarity: {}        # PT+Sim: label of the nearest source pair under cpa.cost (no OT)
  cpa: {}               # the paper's CPA, solver knobs in `cpa`
  cpa_fused:            # beyond the paper: fused GW with a cross-task cost on action-only features
    alpha: 0.5          # weight of the GW term (1 - alpha: action-feature cost)
    action_features: [magnitude, smoothness, autocorrelation, spread]
  noisy:
    flip_fraction: 0.1  # paper: 0.1, 0.2, 0.3
  mixed:
    oracle_labels: 10   # few-shot: this many scripted labels, the rest CPA (paper: 0..20 of 100)
  few_shot_oracle:      # PT's few-shot baseline: only the mixed set's oracle pairs, scripted labels
    oracle_labels: 10   # must equal mixed.oracle_labels (checked)
  proximity_prior: {}   # no source: a hand nearer the object is better (mean hand-object distance; harness baseline)
  random_prior:         # no source: segments further from uniform-random target rollouts are better
    anchor_episodes: 4  # uniform-random episodes of the target env (own seed stream)
    rollout_length: 500
    anchor_segments: 64
    knn_k: 6            # novelty = mean over a segment's steps of the distance to the 6th nearest random state
                        # (the harness rows' "knn_k 5" counted from 0: the same 6th neighbour)
    state_stride: 5     # every 5th random state is a reference
  cpa_rank:             # beyond the paper: anchored fused GW + rank aggregation (pipeline/labels/rank.py)
    anchor_episodes: 4
    rollout_length: 500
    anchor_segments: 64
    knn_k: 6
    state_stride: 5
    batch_size: 16      # N target segments per GW problem (label-accuracy harness, mean of 8 pairs x 3 seeds:
                        # 8 -> 16 took curriculum 80.9 -> 82.8, scripted 85.6 -> 87.7; 32: 82.1)
    anchors_per_problem: 4   # R random anchors per problem, pinned to the source's least-preferred rows
    appearances: 3      # problems each target segment appears in
    alpha: 0.7          # GW term weight; 1 - alpha: the anchor pin and the cross-task cost (at N = 16:
                        # 0.5 -> 0.7 took curriculum 82.8 -> 83.5, scripted 87.7 -> 88.5; 0.8: 83.2)
    descriptor_weight: 0.7  # rank fusion with a Bradley-Terry model fitted on the source's pairs over shared_features
                        # (harness, curriculum, 8 pairs x 3 seeds: 0 -> 83.5, 0.3 -> 84.8, 0.5 -> 85.0, 0.7 -> 85.3, 1 -> 83.9;
                        # the source-free proximity_prior alone: 85.2. README: label methods)
    prior_weight: 0.0   # rank fusion with random_prior (0: transfer only)
    margin: 0.0         # score differences within it are labelled 0.5
    max_iter: 20        # outer GW iterations (cpa.max_iter for CPA): all-pairs accuracy on faucet-close ->
                        # door-close was 0.814 at 200 and 0.815 at 20, at 2.6x less time
    epsilon: 0.1        # all-pairs accuracy on faucet-close -> window-open (curriculum): 0.735 at 0.05, 0.750 at 0.1, 5.8x faster
    shared_features: [hand_object_distance, hand_object_min_distance, object_lift]  # cross-task cost and descriptor model; where the suite places
                        # hand and object (Meta-World, Robomimic; else skipped, counted 0). object_lift (harness, 3 seeds): Meta-World
                        # unchanged (85.3 on the 8 pairs, 79.9 held-out), Robomimic lift 45.3 -> 52.3, can 65.3 -> 70.7

iql:                    # policy@<run>: IQL, paper Table 4 (Meta-World); all seeds of a run batched in one model
  hidden: [256, 256]    # actor, critic, value
  learning_rate: 3.0e-4 # Adam
  actor_schedule: cosine  # IQL decays the actor's rate to 0 over `steps`
  discount: 0.99        # quick store, 5 x 50: ground truth 42.0 / 47.6 / 66.0 / 63.2% at 0.95 / 0.98 / 0.995 / 0.999
                        # (0.99: 57.6), PT 99.2 / 97.6 / 94.8 / 89.6% (0.99: 92.8): none lifts the ground truth to 80. README
  expectile: 0.7
  temperature: 3.0      # beta (Robomimic: 0.5); ground truth, 5 x 50: window-open 34.0 / 58.0 / 22.0% at 1 / 3 / 10,
                        # drawer-open 83.2 / 57.6 / 8.4 / 0.0% at 0 / 0.3 / 1 / 3 (weighting hurts there). README: Results
  max_weight: 100.0     # exp-advantage weights clipped, as IQL
  dropout: 0.0          # actor dropout (Robomimic: 0.1)
  tau: 0.005            # target-critic Polyak rate
  # measured on the quick curriculum window-open store (120k steps, 94 of 240 episodes succeed), 5 seeds x 50
  # episodes: at batch 256 the ground truth reached 57.6% at 8000 steps and 74.4% at 16000 (advantage-weight std
  # 0.6 at 8000: near behaviour cloning). README: how the recipe was chosen.
  steps: 32000          # gradient steps (PT's code: 1e6); the quick budget. Values need updates more than samples:
  batch_size: 64        # at the samples of 256 x 8000, 64 x 32000 lifted the ground truth from 57.6% to 98.0% (128 x
                        # 16000: 71.6%; the control 24.0 -> 30.8%). Per sample 1.22x the time in float32, 1.75x with
                        # bfloat16 products (benchmarks/iql_throughput.py). IQL's code and the paper profile: 256
  eval_interval: 8000   # learning-curve point every N steps
  normalise_ground_truth: true  # ground-truth rewards x episode_length / (max - min return), as PT/IQL
  reward_models: ensemble_mean  # per_seed: IQL seed s on reward model s (PT); ensemble_mean: every IQL seed on the
                        # mean of the run's 5 normalised models, renormalised (PEBBLE's ensemble reward). Measured on
                        # the quick pair (5 seeds x 10 curve episodes, step 8000): PT 96% (per_seed 72%), RPT+CPA-rank
                        # 70% (58%): one poor model no longer sinks its seed; dvc repro (5 x 50): PT 94.8%, RPT+CPA-rank
                        # 78.8% (per_seed 68.8, 61.6). Intervals are then over IQL seeds on one ensemble: two more
                        # ensembles (reward seeds 5-9, 10-14) gave PT 53.2 / 99.6%, RPT+CPA-rank 63.6 / 100%. README: Results
  reward_cap_quantile: null  # clip each row's step rewards at this quantile before that scaling (null: off); 0.5
                        # lifted ground truth to 98% but cut PT to 52% (per_seed, curve), and on ensemble_mean lowered
                        # PT and RPT+CPA-rank on both ensembles tried (5 x 50; README: Results); 0.75: ground truth
                        # 58.8 -> 90.4%, PT 92.8 -> 90.8%, RPT+CPA-rank 82.8 -> 74.0% (5 x 50): off
  threads: 2            # torch CPU threads (0 = all): DVC runs one stage at a time, and 2 threads ran the compiled
                        # 5-seed step 1.8x faster than 1 on the first machine (313 vs 173 seed-steps/s), 1.45x on a later
                        # 2-core VM (114 vs 79), 1.98x on another (193.5 vs 97.8; benchmarks/iql_processes.py); use 1
                        # when other jobs share the cores
  compile: true         # torch.compile the update step (inductor on CPU, CUDA graphs on CUDA); false = eager
  matmul_dtype: auto     # bfloat16 products (every layer's but the output layer's; parameters, Adam and losses float32)
                        # where the device runs them natively (CUDA; a CPU with AVX512-BF16 or AMX), float32 elsewhere. On a
                        # 2-core AVX512-BF16 CPU the compiled 5-seed step ran 2.2x faster in bfloat16 (quick store, 5 seeds
                        # x 8000 steps, 5 x 50 episodes: ground truth 58.0%, float32 58.8; PT 93.6%, 92.8); on a 2-core
                        # AVX2 CPU (no native bfloat16) it ran 22x slower (3.6 vs 78 seed-steps/s, 1 thread), hence auto.
                        # train.json records the dtype run. benchmarks/iql_throughput.py; README: Results
  robomimic: {temperature: 0.5, dropout: 0.1}  # per-suite override for Robomimic targets (paper Table 4)

ipl:                    # ipl@<run>: Inverse Preference Learning, IQL variant (no reward model); all seeds batched
  # defaults: the IPL repo's configs/metaworld/ipl_iql.yaml (github.com/jhejna/inverse-preference-learning)
  hidden: [256, 256]    # IPL: [256, 256, 256]; quick: IQL's quick nets (a 3-layer step costs 2.2x on 2 CPU cores)
  learning_rate: 3.0e-4 # Adam, all networks (IPL optim_kwargs.lr)
  actor_schedule: constant  # IPL: schedule null
  discount: 0.99
  expectile: 0.75       # IPL expectile
  temperature: 3.0      # 1 / beta, IPL beta 0.3333
  max_weight: 100.0     # IPL clip_score
  dropout: 0.0
  tau: 0.005            # IPL tau (Polyak rate of the target critics)
  chi2_coeff: 3.0       # IPL chi2_coeff: weight of mean(r^2), r = Q(s,a) - gamma V(s')
  chi2_replay_weight: 0.5   # IPL: offline vs segment transitions in the chi^2 term
  value_replay_weight: 0.5  # IPL: ... in the value's expectile loss
  policy_replay_weight: 0.5 # IPL: ... in the actor's AWR loss
  steps: 6000           # IPL: 200000; quick: IQL's earlier quick budget (6000 x 256)
  batch_size: 256       # offline transitions per step (IPL replay batch_size)
  feedback_batch_size: 16   # label pairs per step (IPL feedback batch_size)
  segment_subsample: 16     # random crop of each labelled segment (IPL subsample_size; segments of 25 there)
  eval_interval: 2000   # learning-curve point every N steps (IPL eval_freq: 2500)
  threads: 1            # torch CPU threads (0 = all)

eval:                   # evaluate@<run>: deterministic policy on seeded envs, success = flag at any step
  episodes: 50          # final evaluation, per seed
  curve_episodes: 10    # per seed at each learning-curve point
  num_envs: 10          # environments stepped together (batched inference)
  workers: 2            # processes stepping them (1 = in this stage's process); results do not depend on it
  episode_length: 500
  env_seed: 1000000     # episode k of every seed runs on env seed env_seed + k

video:                  # reports/videos/<run>.gif of the final policy (needs libosmesa6 on CPU, libegl1 on GPU)
  enabled: true
  episodes: 2
  seed_index: 0         # which seed of the run
  frame_every: 4
  size: 240             # frame side in pixels
  camera: corner        # a Meta-World model camera (corner, topview, behindGripper, ...), turned upright
  robomimic_camera: agentview  # robosuite camera for Robomimic tasks (Robomimic's own datasets use it too)
  fps: 15
  format: gif           # mp4 needs imageio-ffmpeg
  backend: auto         # MUJOCO_GL: auto = egl with CUDA, else osmesa

pt:                     # reward@<run>: Preference Transformer (paper Table 3), shared by RPT and PT+Semi
  embed_dim: 64         # paper: 256; 64 keeps a quick reward run near 3-5 min on 2 CPU cores
  num_layers: 1
  num_heads: 4
  pref_attn_dim: 64     # query/key size of the preference attention layer (PT: 256)
  dropout: 0.1
  batch_size: 256
  epochs: 80            # 100 labels -> 1 step per epoch; 40 underfit (RPT on the quick pair's cpa_rank labels: train-label
                        # acc 0.80 at 40, 0.86 at 80; all-pairs oracle acc 0.713 -> 0.758, return Pearson 0.586 -> 0.656)
  lr: 1.0e-3            # paper: 1e-4 over thousands of steps; 80 steps need a larger rate
  weight_decay: 1.0e-4
  betas: [0.9, 0.99]
  warmup_fraction: 0.1  # linear warm-up, then cosine decay to 0
  holdout_fraction: 0.1 # 10% of the labels held out: the held-out metrics
  checkpoint: final     # final | best_heldout (lowest held-out CE). 10 held-out labels are too few to choose by: on the
                        # quick pair best_heldout kept epoch 0 (an untrained model) for 1 of 5 seeds of PT, PT+CPA and RPT+CPA
  eval_every: 1
  relabel_batch: 256     # windows per forward pass (memory: S x batch x heads x 4H^2 floats of attention)
  threads: 2            # torch CPU threads (0 = all): DVC runs one stage at a time; 2 threads ran a 5-seed RPT
                        # step 1.5x faster than 1 here (2.05 vs 3.12 s); use 1 when other jobs share the cores

rpt:                    # Robust PT (Eq. 7-10), paper defaults
  lambda: 0.1           # weight of the sampled-reward CE
  alpha: 0.01           # weight of the entropy floor
  eta: 100.0            # entropy margin, on the joint entropy of the segment (entropy_reduction: sum)
  samples: 5            # K
  entropy_reduction: sum  # sum: joint entropy of the H per-step Gaussians | mean: per-step entropy
  aggregate: sum        # segment score: sum of per-step reward means (Bradley-Terry, Eq. 1) | mean
  min_log_var: -10.0
  max_log_var: 10.0

pt_semi:                # PT+Semi (SURF): pseudo-labels of confident unlabelled target pairs
  tau: 0.99
  lambda_semi: 1.0
  unlabeled_batch: 256

control:                # baselines@<target>: IQL on a constant reward, the no-preference baseline
  seeds: 5              # also the seeds of the ground-truth reference, IQL on the task's own reward, trained with it

task_similarity:        # task similarity of every source x target pair (paper App. F.1, `pearl task-similarity`)
  max_transitions: 5000  # (s, a, s') transitions subsampled per task
  holdout_fraction: 0.2 # source transitions kept out of the RBM: the JSD's reference error distribution
  std_floor: 0.01       # per-channel std floor when standardising (constant channels, e.g. a fixed goal)
  jsd_bins: 30          # shared histogram bins over log reconstruction errors
  rbm:                  # Gaussian-Bernoulli RBM on the source's standardised (s, a, s') (Ammar et al. 2014), CD-k
    hidden: 32
    cd_k: 1
    steps: 300
    batch_size: 64
    lr: 1.0e-3          # Adam on the CD free-energy gap
  vae:                  # per-task VAE on standardised (s, a); latent distance under the source's VAE
    latent_dim: 8
    hidden: 64
    steps: 400
    batch_size: 128
    lr: 1.0e-3
    beta: 1.0           # weight of the KL term
  threads: 1            # torch CPU threads (0 = all)

# The results table (paper Table 1): each column is trained on every (source, target) pair of
# sources x targets, so `dvc exp run -S targets=[door-close]` just works. A cell's run name is
# <source>-<target>-<labels>-<reward> (IPL: -ipl); its stages are reward@, policy@ and
# evaluate@<source>-<target>-column<i> (ipl@...-column<i>), DVC naming a matrix member by the
# column's index. Cross-suite pairs (Meta-World x Robomimic) are no cell: their stages only write
# "not applicable" records. The label-free control and the ground-truth reference run once per target as baselines@<target>.
columns:                # IQL on a reward model's rewards
  - {labels: scripted, reward: pt, policy: iql, seeds: 5}    # PT (oracle labels)
  - {labels: similarity, reward: pt, policy: iql, seeds: 5}  # PT+Sim
  - {labels: cpa, reward: pt, policy: iql, seeds: 5}         # PT+CPA
  - {labels: cpa, reward: rpt, policy: iql, seeds: 5}        # RPT+CPA
  - {labels: cpa_rank, reward: rpt, policy: iql, seeds: 5}   # RPT+CPA-rank (ours)
# IPL columns (IPL learns from the labels directly). Off in the quick profile: IPL costs ~2x an
# IQL step here; the paper profile has IPL and IPL+CPA.
ipl_columns: []
# Extra cells by name, beside the columns' (stages reward-run@, policy-run@, evaluate-run@<run>,
# ipl-run@<run>): {source, target, labels, reward, policy, seeds}; the studies set these.
runs: {}
ipl_runs: {}
