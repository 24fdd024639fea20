# PEARL paper-scale profile: ONLY the keys where the paper differs from profiles/quick.yaml.
# `pearl profile paper` writes params.yaml = profiles/quick.yaml deep-merged with this file and
# validates it (`pearl profile quick` switches back). Merge rule (pipeline/profiles.py): config
# sections (pt, target.pebble, ...) merge key by key; scalars, lists and name-keyed maps (runs,
# ipl_runs, target.pebble.budgets, labels.num_labels_by_target, ...) replace quick's value whole.
profile: paper

# DVC matrix axes (flat lists of Meta-World v3 and Robomimic task names). The labels matrix crosses
# every source with every target: the 8 cross-suite pairs (square-mh -> Meta-World, Meta-World ->
# can-mh/lift-mh) write an empty label set marked "not applicable" (stages/labels.py) and no run uses them
sources: [button-press, faucet-close, square-mh]
targets: [window-open, door-close, drawer-open, sweep-into, can-mh, lift-mh]

target:
  collector: pebble     # the paper's (App. C.2) | scripted (fast mixture)
  num_segments: 4000    # PEBBLE feedback buffers hold 2000-8000 pairs
  scripted:
    episodes_per_level: 50
    random_episodes: 50
  pebble:
    budget: {steps: 120000, max_feedback: 2000}  # the paper's (App. C.2) per task (reward_batch: quick's 100):
    budgets:            # labels spread over the run: sessions every num_interact steps from step 10k
      window-open: {steps: 120000, max_feedback: 2000, reward_batch: 100}
      door-close: {steps: 120000, max_feedback: 2000, reward_batch: 100}
      drawer-open: {steps: 400000, max_feedback: 4000, reward_batch: 60}
      sweep-into: {steps: 400000, max_feedback: 8000, reward_batch: 120}
    eval_every: 10000   # learning curve: reports/pebble/<task>.tsv
    cpu_threads: 0      # torch's default (paper scale is meant for a GPU or a many-core machine)

robomimic:              # paper pairs: square-mh -> can-mh, lift-mh (in sources/targets above)
  demos_per_operator: 50 # Robomimic MH: 50 per operator, 2 operators per level

labels:
  num_labels_by_target: {window-open: 100, door-close: 100, drawer-open: 500, sweep-into: 1000, can-mh: 500, lift-mh: 500}   # the paper's counts

iql:
  steps: 1000000        # gradient steps, as PT's train_offline.py
  batch_size: 256       # as IQL's and PT's train_offline.py (quick: 64)
  reward_models: per_seed  # PT's train_offline.py: each run's IQL on its own reward model
  eval_interval: 5000   # as PT's train_offline.py
  matmul_dtype: float32 # the paper's IQL in float32 (quick: auto, bfloat16 where native)

ipl:                    # the IPL repo's configs/metaworld/ipl_iql.yaml
  hidden: [256, 256, 256]  # IPL network_kwargs.hidden_layers
  steps: 200000         # IPL trainer_kwargs.total_steps
  eval_interval: 2500   # IPL eval_freq

pt:                     # paper Table 3
  embed_dim: 256
  pref_attn_dim: 256
  epochs: 10000         # as the n_epochs of PT's README command
  lr: 1.0e-4
  eval_every: 10
  relabel_batch: 1024
  threads: 0            # torch CPU threads (0 = all)

task_similarity:
  max_transitions: 100000  # (s, a, s') transitions subsampled per task
  rbm:
    steps: 5000
  vae:
    steps: 5000

# Table 1's columns on its pairs: sources x targets gives the eight Meta-World pairs and the two
# Robomimic ones (square-mh -> can-mh, lift-mh); the cross-suite pairs are no cell. Robomimic cells
# train IQL with iql.robomimic (temperature 0.5, dropout 0.1), 500 labels, H=100. PT+Sim
# square-mh -> lift-mh is "not applicable" (observation dims 53 vs 49, the paper's footnote): its
# stages write "n/a" records and the report shows the reason. Square and Can both have 53 dims, so
# PT+Sim square-mh -> can-mh is defined and runs here (the paper's table shows "-" there).
columns:
  - {labels: scripted, reward: pt, policy: iql, seeds: 5}       # PT
  - {labels: scripted, reward: pt_semi, policy: iql, seeds: 5}  # PT+Semi
  - {labels: similarity, reward: pt, policy: iql, seeds: 5}     # PT+Sim
  - {labels: cpa, reward: pt, policy: iql, seeds: 5}            # PT+CPA
  - {labels: cpa, reward: rpt, policy: iql, seeds: 5}           # RPT+CPA
  - {labels: cpa_rank, reward: rpt, policy: iql, seeds: 5}      # RPT+CPA-rank (ours)
ipl_columns:
  - {labels: scripted, reward: none, policy: ipl, seeds: 5}     # IPL
  - {labels: cpa, reward: none, policy: ipl, seeds: 5}          # IPL+CPA
