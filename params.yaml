# PEARL pipeline parameters: the single source of every knob, validated by pipeline/config.py
# (unknown keys and bad values are errors). This is the quick profile that finishes on a 2-core
# laptop; `pearl profile paper` (= cp profiles/paper.yaml params.yaml) switches to the paper's scale.
profile: quick
seed: 0
device: auto            # auto = CUDA when present, else CPU

# DVC matrix axes (flat lists of Meta-World v3 task names)
sources: [faucet-close]
targets: [window-open]

source:                 # source@<task>: the paper's M=4 trajectories of H=50 steps
  num_trajectories: 4   # M
  segment_length: 50    # H
  expert_fraction: 0.5  # M/2 scripted expert, M/2 uniform random

target:                 # target@<task>
  collector: scripted   # scripted (fast mixture) | pebble (the paper's, see issue 3)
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
