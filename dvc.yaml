# PEARL DAG. Matrix axes come from params.yaml (flat lists); every stage lists exactly the params
# it reads, so `dvc exp run -S key=value` reruns only what depends on that key. Code deps: every
# project module a stage's `pearl` command runs, imported lazily or not (tests/test_dvc_deps.py
# computes the import closures and fails naming the stage and module when a dep is missing).
#
# The results table: reward@, policy@ and evaluate@ (and ipl@) cross every column of `columns`
# (`ipl_columns`) with every (source, target) pair. DVC names a member by the column's index,
# e.g. reward@faucet-close-window-open-column3; its outputs carry the run name
# <source>-<target>-<labels>-<reward>. The *-run stages are the extra cells of `runs`/`ipl_runs`.
stages:
  validate:             # params.yaml through pipeline/config.py first: the labels stage depends on its marker,
                        # so an unknown label method is reported by our validator, not by DVC as a missing
                        # `labels.<method>` params key (stages/validate.py)
    cmd: pearl validate --out data/params.ok
    deps:
      - stages/__init__.py
      - stages/cli.py       # the `pearl` entry point: its start-up callback runs before every command
      - stages/common.py
      - pipeline/__init__.py
      - pipeline/atomic.py
      - pipeline/artifacts.py
      - pipeline/config.py  # validates params.yaml, checking task names with pipeline/suites
      - pipeline/schema.py
      - pipeline/labels/__init__.py
      - pipeline/labels/registry.py  # the label methods' params groups (config reads them)
      - pipeline/reward/__init__.py
      - pipeline/reward/registry.py  # the reward kinds (this stage checks every cell's reward against them)
      - pipeline/envs
      - pipeline/suites   # the task suites: any file in it (a new suite needs no edit here)
      - stages/validate.py
      - pipeline/runners/__init__.py  # the stage runners (pipeline/runners): the stage's IO and orchestration
      - pipeline/runners/validate.py
      - pipeline/report.py  # the report's column names (no two table columns may share one)
      - pipeline/stats.py
    params:
      - params.yaml:        # every key
    outs:
      - data/params.ok:
          cache: false

  source:
    matrix:
      task: ${sources}
    cmd: pearl source ${item.task} --out data/source/${item.task}.zarr
    deps:
      - stages/__init__.py
      - stages/cli.py       # the `pearl` entry point: its start-up callback runs before every command
      - stages/common.py
      - pipeline/__init__.py
      - pipeline/atomic.py
      - pipeline/artifacts.py
      - pipeline/config.py  # validates params.yaml, checking task names with pipeline/suites
      - pipeline/schema.py
      - pipeline/labels/__init__.py
      - pipeline/labels/registry.py  # the label methods' params groups (config reads them)
      - pipeline/envs
      - pipeline/suites   # the task suites: any file in it (a new suite needs no edit here)
      - stages/source.py
      - pipeline/runners/__init__.py  # the stage runners (pipeline/runners): the stage's IO and orchestration
      - pipeline/runners/source.py
      - pipeline/collect/__init__.py
      - pipeline/collect/metaworld.py         # the suites' collectors (pipeline/suites/collect.py imports
      - pipeline/collect/robomimic.py         # them all: the target collectors below come with them)
      - pipeline/collect/source.py
      - pipeline/collect/rollout.py
      - pipeline/collect/scripted.py          # segment sampling of the Robomimic hdf5 reader
      - pipeline/collect/curriculum.py
      - pipeline/collect/pebble.py
      - pipeline/collect/pebble_reward.py
      - pipeline/collect/robomimic_source.py  # Robomimic sources (issue 7)
      - pipeline/collect/robomimic_mh.py
      - pipeline/collect/robomimic_hdf5.py
      - pipeline/rl/__init__.py
      - pipeline/rl/sac.py
      - pipeline/labels/teacher.py
    params:
      - seed
      - source
      - robomimic
    outs:
      - data/source/${item.task}.zarr

  target:
    matrix:
      task: ${targets}
    cmd: pearl target ${item.task} --out data/target/${item.task}.zarr --curve reports/pebble/${item.task}.tsv
    deps:
      - stages/__init__.py
      - stages/cli.py       # the `pearl` entry point: its start-up callback runs before every command
      - stages/common.py
      - pipeline/__init__.py
      - pipeline/atomic.py
      - pipeline/artifacts.py
      - pipeline/config.py  # validates params.yaml, checking task names with pipeline/suites
      - pipeline/schema.py
      - pipeline/labels/__init__.py
      - pipeline/labels/registry.py  # the label methods' params groups (config reads them)
      - pipeline/envs
      - pipeline/suites   # the task suites: any file in it (a new suite needs no edit here)
      - stages/target.py
      - pipeline/runners/__init__.py  # the stage runners (pipeline/runners): the stage's IO and orchestration
      - pipeline/runners/target.py
      - pipeline/collect/__init__.py
      - pipeline/collect/metaworld.py         # the suites' collectors (pipeline/suites/collect.py imports
      - pipeline/collect/robomimic.py         # them all: the source collectors below come with them)
      - pipeline/collect/scripted.py
      - pipeline/collect/rollout.py
      - pipeline/collect/pebble.py
      - pipeline/collect/pebble_reward.py
      - pipeline/collect/pebble_curve.py
      - pipeline/collect/curriculum.py
      - pipeline/collect/source.py
      - pipeline/collect/robomimic_source.py
      - pipeline/collect/robomimic_mh.py      # Robomimic targets (issue 7)
      - pipeline/collect/robomimic_hdf5.py
      - pipeline/rl/__init__.py
      - pipeline/rl/sac.py
      - pipeline/labels/teacher.py
    params:
      - seed
      - device            # PEBBLE trains on it
      - target
      - sac               # read by the pebble collector only
      - robomimic         # read for Robomimic tasks only
    outs:
      - data/target/${item.task}.zarr
    plots:                # PEBBLE learning curve (header only unless the collector is pebble)
      - reports/pebble/${item.task}.tsv:
          cache: false
          x: step
          y: success_rate

  labels:               # labels@<source>-<target>-<method>: a method of pipeline/labels/registry.py
    matrix:
      source: ${sources}
      target: ${targets}
      method: ${labels.methods}
    cmd: >-
      pearl labels ${item.source} ${item.target} ${item.method}
      --source-store data/source/${item.source}.zarr --target-store data/target/${item.target}.zarr
      --out data/labels/${item.source}-${item.target}-${item.method}.zarr
      --metrics reports/labels/${item.source}-${item.target}-${item.method}.json
    deps:
      - data/params.ok      # stage validate: our validator runs before DVC looks up labels.${item.method}
      - data/source/${item.source}.zarr
      - data/target/${item.target}.zarr
      - stages/__init__.py
      - stages/cli.py       # the `pearl` entry point: its start-up callback runs before every command
      - stages/common.py
      - pipeline/__init__.py
      - pipeline/atomic.py
      - pipeline/artifacts.py
      - pipeline/config.py  # validates params.yaml, checking task names with pipeline/suites
      - pipeline/schema.py
      - pipeline/labels/__init__.py
      - pipeline/labels/registry.py  # the label methods' params groups (config reads them)
      - pipeline/envs
      - pipeline/suites   # the task suites: any file in it (a new suite needs no edit here)
      - stages/labels.py
      - pipeline/runners/__init__.py  # the stage runners (pipeline/runners): the stage's IO and orchestration
      - pipeline/runners/labels.py
      - pipeline/labels
      - pipeline/collect/__init__.py
      - pipeline/collect/rollout.py   # random_prior / cpa_rank roll the target env out (label-free anchors)
    params:             # every method samples its pairs with cpa's K-means and batch settings
      - seed
      - cpa
      - labels.num_labels
      - labels.num_labels_by_target
      - labels.${item.method}
    outs:
      - data/labels/${item.source}-${item.target}-${item.method}.zarr
    metrics:
      - reports/labels/${item.source}-${item.target}-${item.method}.json:
          cache: false

  reward:               # reward@<source>-<target>-column<i>: PT | RPT | PT+Semi for all seeds of a cell, batched; relabels the target
    matrix:             # every column on every pair of sources x targets (cross-suite members write "n/a" records)
      source: ${sources}
      target: ${targets}
      column: ${columns}
    cmd: >-
      pearl reward --labels data/labels/${item.source}-${item.target}-${item.column.labels}.zarr
      --target data/target/${item.target}.zarr --model ${item.column.reward} --num-seeds ${item.column.seeds}
      --out data/rewards/${item.source}-${item.target}-${item.column.labels}-${item.column.reward} --metrics reports/rewards/${item.source}-${item.target}-${item.column.labels}-${item.column.reward}.json
    deps:
      - data/labels/${item.source}-${item.target}-${item.column.labels}.zarr
      - data/target/${item.target}.zarr
      - stages/__init__.py
      - stages/cli.py       # the `pearl` entry point: its start-up callback runs before every command
      - stages/common.py
      - pipeline/__init__.py
      - pipeline/atomic.py
      - pipeline/artifacts.py
      - pipeline/config.py  # validates params.yaml, checking task names with pipeline/suites
      - pipeline/schema.py
      - pipeline/labels/__init__.py
      - pipeline/labels/registry.py  # the label methods' params groups (config reads them)
      - pipeline/envs
      - pipeline/suites   # the task suites: any file in it (a new suite needs no edit here)
      - stages/reward.py
      - pipeline/runners/__init__.py  # the stage runners (pipeline/runners): the stage's IO and orchestration
      - pipeline/runners/reward.py
      - pipeline/not_applicable.py
      - pipeline/reward
      - pipeline/malloc.py   # glibc malloc tuning (train_and_relabel)
      - pipeline/scaling.py  # the reward-scaling rule (relabelling and ground truth)
    params:           # PT runs track pt only; RPT adds rpt, PT+Semi adds pt_semi
      - seed
      - device
      - pt
      - ${item.column.reward}
    outs:
      - data/rewards/${item.source}-${item.target}-${item.column.labels}-${item.column.reward}
    metrics:
      - reports/rewards/${item.source}-${item.target}-${item.column.labels}-${item.column.reward}.json:
          cache: false

  reward-run:           # reward-run@<run>: the same for an extra cell of `runs`
    foreach: ${runs}
    do:
      cmd: >-
        pearl reward --labels data/labels/${item.source}-${item.target}-${item.labels}.zarr
        --target data/target/${item.target}.zarr --model ${item.reward} --num-seeds ${item.seeds}
        --out data/rewards/${key} --metrics reports/rewards/${key}.json
      deps:
        - data/labels/${item.source}-${item.target}-${item.labels}.zarr
        - data/target/${item.target}.zarr
        - stages/__init__.py
        - stages/cli.py         # the `pearl` entry point: its start-up callback runs before every command
        - stages/common.py
        - pipeline/__init__.py
        - pipeline/atomic.py
        - pipeline/artifacts.py
        - pipeline/config.py  # validates params.yaml, checking task names with pipeline/suites
        - pipeline/schema.py
        - pipeline/labels/__init__.py
        - pipeline/labels/registry.py  # the label methods' params groups (config reads them)
        - pipeline/envs
        - pipeline/suites   # the task suites: any file in it (a new suite needs no edit here)
        - stages/reward.py
        - pipeline/runners/__init__.py  # the stage runners (pipeline/runners): the stage's IO and orchestration
        - pipeline/runners/reward.py
        - pipeline/not_applicable.py
        - pipeline/reward
        - pipeline/malloc.py   # glibc malloc tuning (train_and_relabel)
        - pipeline/scaling.py  # the reward-scaling rule (relabelling and ground truth)
      params:           # PT runs track pt only; RPT adds rpt, PT+Semi adds pt_semi
        - seed
        - device
        - pt
        - ${item.reward}
      outs:
        - data/rewards/${key}
      metrics:
        - reports/rewards/${key}.json:
            cache: false

  policy:               # policy@<source>-<target>-column<i>: IQL on the cell's relabelled rewards, all seeds batched
    matrix:             # every column on every pair of sources x targets (cross-suite members write "n/a" records)
      source: ${sources}
      target: ${targets}
      column: ${columns}
    cmd: >-
      pearl policy --target data/target/${item.target}.zarr --rewards data/rewards/${item.source}-${item.target}-${item.column.labels}-${item.column.reward}/rewards.zarr
      --out data/policies/${item.source}-${item.target}-${item.column.labels}-${item.column.reward} --curves reports/curves/${item.source}-${item.target}-${item.column.labels}-${item.column.reward}.tsv
    deps:
      - data/target/${item.target}.zarr
      - data/rewards/${item.source}-${item.target}-${item.column.labels}-${item.column.reward}
      - stages/__init__.py
      - stages/cli.py       # the `pearl` entry point: its start-up callback runs before every command
      - stages/common.py
      - pipeline/__init__.py
      - pipeline/atomic.py
      - pipeline/artifacts.py
      - pipeline/config.py  # validates params.yaml, checking task names with pipeline/suites
      - pipeline/schema.py
      - pipeline/labels/__init__.py
      - pipeline/labels/registry.py  # the label methods' params groups (config reads them)
      - pipeline/envs
      - pipeline/suites   # the task suites: any file in it (a new suite needs no edit here)
      - stages/policy.py
      - pipeline/rl/updates.py
      - pipeline/runners/__init__.py  # the stage runners (pipeline/runners): the stage's IO and orchestration
      - pipeline/runners/policy.py
      - pipeline/runners/policy_folder.py
      - pipeline/not_applicable.py
      - pipeline/evaluate.py
      - pipeline/env_workers.py  # evaluation's environment worker processes
      - pipeline/rl/__init__.py
      - pipeline/rl/iql.py
      - pipeline/scaling.py  # the reward-scaling rule (relabelling and ground truth)
      - pipeline/rl/nets.py
      - pipeline/malloc.py   # glibc malloc tuning (each update re-allocates its activations)
    params:
      - seed
      - device
      - iql
      - eval
    outs:
      - data/policies/${item.source}-${item.target}-${item.column.labels}-${item.column.reward}
    plots:
      - reports/curves/${item.source}-${item.target}-${item.column.labels}-${item.column.reward}.tsv:
          cache: false
          x: step
          y: success_mean

  policy-run:
    foreach: ${runs}
    do:
      cmd: >-
        pearl policy --target data/target/${item.target}.zarr --rewards data/rewards/${key}/rewards.zarr
        --out data/policies/${key} --curves reports/curves/${key}.tsv
      deps:
        - data/target/${item.target}.zarr
        - data/rewards/${key}
        - stages/__init__.py
        - stages/cli.py         # the `pearl` entry point: its start-up callback runs before every command
        - stages/common.py
        - pipeline/__init__.py
        - pipeline/atomic.py
        - pipeline/artifacts.py
        - pipeline/config.py  # validates params.yaml, checking task names with pipeline/suites
        - pipeline/schema.py
        - pipeline/labels/__init__.py
        - pipeline/labels/registry.py  # the label methods' params groups (config reads them)
        - pipeline/envs
        - pipeline/suites   # the task suites: any file in it (a new suite needs no edit here)
        - stages/policy.py
        - pipeline/rl/updates.py
        - pipeline/runners/__init__.py  # the stage runners (pipeline/runners): the stage's IO and orchestration
        - pipeline/runners/policy.py
        - pipeline/runners/policy_folder.py
        - pipeline/not_applicable.py
        - pipeline/evaluate.py
        - pipeline/env_workers.py  # evaluation's environment worker processes
        - pipeline/rl/__init__.py
        - pipeline/rl/iql.py
        - pipeline/scaling.py  # the reward-scaling rule (relabelling and ground truth)
        - pipeline/rl/nets.py
        - pipeline/malloc.py   # glibc malloc tuning (each update re-allocates its activations)
      params:
        - seed
        - device
        - iql
        - eval
      outs:
        - data/policies/${key}
      plots:
        - reports/curves/${key}.tsv:
            cache: false
            x: step
            y: success_mean

  evaluate:             # evaluate@<source>-<target>-column<i>: success over eval.episodes seeded episodes per seed, and a video
    matrix:             # every column on every pair of sources x targets (cross-suite members write "n/a" records)
      source: ${sources}
      target: ${targets}
      column: ${columns}
    cmd: pearl evaluate --policy data/policies/${item.source}-${item.target}-${item.column.labels}-${item.column.reward} --out reports/eval/${item.source}-${item.target}-${item.column.labels}-${item.column.reward}.json --video reports/videos/${item.source}-${item.target}-${item.column.labels}-${item.column.reward}.gif
    deps:
      - data/policies/${item.source}-${item.target}-${item.column.labels}-${item.column.reward}
      - stages/__init__.py
      - stages/cli.py       # the `pearl` entry point: its start-up callback runs before every command
      - stages/common.py
      - pipeline/__init__.py
      - pipeline/atomic.py
      - pipeline/artifacts.py
      - pipeline/config.py  # validates params.yaml, checking task names with pipeline/suites
      - pipeline/schema.py
      - pipeline/labels/__init__.py
      - pipeline/labels/registry.py  # the label methods' params groups (config reads them)
      - pipeline/envs
      - pipeline/suites   # the task suites: any file in it (a new suite needs no edit here)
      - stages/evaluate.py
      - pipeline/rl/updates.py
      - pipeline/runners/__init__.py  # the stage runners (pipeline/runners): the stage's IO and orchestration
      - pipeline/runners/evaluate.py
      - pipeline/runners/policy_folder.py
      - pipeline/not_applicable.py
      - pipeline/evaluate.py
      - pipeline/env_workers.py  # evaluation's environment worker processes
      - pipeline/rl/__init__.py
      - pipeline/rl/iql.py
      - pipeline/scaling.py  # the reward-scaling rule (relabelling and ground truth)
      - pipeline/rl/nets.py
      - pipeline/video.py
    params:
      - iql.threads  # evaluation's torch threads (pipeline/runners/evaluate.py)
      - device
      - eval
      - video
    metrics:          # the video (if video.enabled) is written beside, untracked; the report links it from here
      - reports/eval/${item.source}-${item.target}-${item.column.labels}-${item.column.reward}.json:
          cache: false

  evaluate-run:
    foreach: ${runs}
    do:
      cmd: pearl evaluate --policy data/policies/${key} --out reports/eval/${key}.json --video reports/videos/${key}.gif
      deps:
        - data/policies/${key}
        - stages/__init__.py
        - stages/cli.py         # the `pearl` entry point: its start-up callback runs before every command
        - stages/common.py
        - pipeline/__init__.py
        - pipeline/atomic.py
        - pipeline/artifacts.py
        - pipeline/config.py  # validates params.yaml, checking task names with pipeline/suites
        - pipeline/schema.py
        - pipeline/labels/__init__.py
        - pipeline/labels/registry.py  # the label methods' params groups (config reads them)
        - pipeline/envs
        - pipeline/suites   # the task suites: any file in it (a new suite needs no edit here)
        - stages/evaluate.py
        - pipeline/rl/updates.py
        - pipeline/runners/__init__.py  # the stage runners (pipeline/runners): the stage's IO and orchestration
        - pipeline/runners/evaluate.py
        - pipeline/runners/policy_folder.py
        - pipeline/not_applicable.py
        - pipeline/evaluate.py
        - pipeline/env_workers.py  # evaluation's environment worker processes
        - pipeline/rl/__init__.py
        - pipeline/rl/iql.py
        - pipeline/scaling.py  # the reward-scaling rule (relabelling and ground truth)
        - pipeline/rl/nets.py
        - pipeline/video.py
      params:
        - iql.threads  # evaluation's torch threads (pipeline/runners/evaluate.py)
        - device
        - eval
        - video
      metrics:          # the video (if video.enabled) is written beside, untracked; the report links it from here
        - reports/eval/${key}.json:
            cache: false

  baselines:            # baselines@<target>: the table's two rows without preferences, trained as one IQL model (the
                        # same store, seeds and params, so they always rerun together; each run's numbers are bit for
                        # bit those it gets alone): the label-free control, IQL on a constant reward, and the
                        # ground-truth reference, IQL on the task's own reward (a perfect reward model); then each evaluated
    matrix:
      target: ${targets}
    cmd: >-
      pearl policy --target data/target/${item.target}.zarr --num-seeds ${control.seeds}
      --rewards constant --out data/policies/control-${item.target} --curves reports/curves/control-${item.target}.tsv
      --rewards ground-truth --out data/policies/ground-truth-${item.target} --curves reports/curves/ground-truth-${item.target}.tsv
      && pearl evaluate --policy data/policies/control-${item.target} --out reports/eval/control-${item.target}.json
      --video reports/videos/control-${item.target}.gif
      && pearl evaluate --policy data/policies/ground-truth-${item.target} --out reports/eval/ground-truth-${item.target}.json
      --video reports/videos/ground-truth-${item.target}.gif
    deps:
      - data/target/${item.target}.zarr
      - stages/__init__.py
      - stages/cli.py       # the `pearl` entry point: its start-up callback runs before every command
      - stages/common.py
      - pipeline/__init__.py
      - pipeline/atomic.py
      - pipeline/artifacts.py
      - pipeline/config.py  # validates params.yaml, checking task names with pipeline/suites
      - pipeline/schema.py
      - pipeline/labels/__init__.py
      - pipeline/labels/registry.py  # the label methods' params groups (config reads them)
      - pipeline/envs
      - pipeline/suites   # the task suites: any file in it (a new suite needs no edit here)
      - stages/policy.py
      - stages/evaluate.py
      - pipeline/rl/updates.py
      - pipeline/runners/__init__.py  # the stage runners (pipeline/runners): the stage's IO and orchestration
      - pipeline/runners/evaluate.py
      - pipeline/runners/policy.py
      - pipeline/runners/policy_folder.py
      - pipeline/not_applicable.py
      - pipeline/evaluate.py
      - pipeline/env_workers.py  # evaluation's environment worker processes
      - pipeline/rl/__init__.py
      - pipeline/rl/iql.py
      - pipeline/scaling.py  # the reward-scaling rule (relabelling and ground truth)
      - pipeline/rl/nets.py
      - pipeline/malloc.py   # glibc malloc tuning (each update re-allocates its activations)
      - pipeline/video.py
    params:
      - seed
      - device
      - control           # control.seeds: both runs' seeds
      - iql
      - eval
      - video
    outs:
      - data/policies/control-${item.target}
      - data/policies/ground-truth-${item.target}
    metrics:
      - reports/eval/control-${item.target}.json:
          cache: false
      - reports/eval/ground-truth-${item.target}.json:
          cache: false
    plots:
      - reports/curves/control-${item.target}.tsv:
          cache: false
          x: step
          y: success_mean
      - reports/curves/ground-truth-${item.target}.tsv:
          cache: false
          x: step
          y: success_mean

  ipl:                  # ipl@<source>-<target>-column<i>: IPL straight from the label set (no reward model), then its evaluation
    matrix:             # every column on every pair of sources x targets (cross-suite members write "n/a" records)
      source: ${sources}
      target: ${targets}
      column: ${ipl_columns}
    cmd: >-
      pearl ipl --labels data/labels/${item.source}-${item.target}-${item.column.labels}.zarr
      --target data/target/${item.target}.zarr --num-seeds ${item.column.seeds}
      --out data/policies/${item.source}-${item.target}-${item.column.labels}-ipl --curves reports/curves/${item.source}-${item.target}-${item.column.labels}-ipl.tsv
      && pearl evaluate --policy data/policies/${item.source}-${item.target}-${item.column.labels}-ipl --out reports/eval/${item.source}-${item.target}-${item.column.labels}-ipl.json --video reports/videos/${item.source}-${item.target}-${item.column.labels}-ipl.gif
    deps:
      - data/labels/${item.source}-${item.target}-${item.column.labels}.zarr
      - data/target/${item.target}.zarr
      - stages/__init__.py
      - stages/cli.py       # the `pearl` entry point: its start-up callback runs before every command
      - stages/common.py
      - pipeline/__init__.py
      - pipeline/atomic.py
      - pipeline/artifacts.py
      - pipeline/config.py  # validates params.yaml, checking task names with pipeline/suites
      - pipeline/schema.py
      - pipeline/labels/__init__.py
      - pipeline/labels/registry.py  # the label methods' params groups (config reads them)
      - pipeline/envs
      - pipeline/suites   # the task suites: any file in it (a new suite needs no edit here)
      - stages/ipl.py
      - stages/evaluate.py
      - pipeline/rl/updates.py
      - pipeline/runners/__init__.py  # the stage runners (pipeline/runners): the stage's IO and orchestration
      - pipeline/runners/evaluate.py
      - pipeline/runners/ipl.py
      - pipeline/runners/policy_folder.py
      - pipeline/not_applicable.py
      - pipeline/reward   # the segment pairs of a label set (pipeline.reward.train)
      - pipeline/scaling.py  # the reward-scaling rule (relabelling and ground truth)
      - pipeline/evaluate.py
      - pipeline/env_workers.py  # evaluation's environment worker processes
      - pipeline/rl/__init__.py
      - pipeline/rl/ipl.py
      - pipeline/rl/iql.py
      - pipeline/rl/nets.py
      - pipeline/malloc.py   # glibc malloc tuning (each update re-allocates its activations)
      - pipeline/video.py
    params:
      - iql.threads  # evaluation's torch threads (pipeline/runners/evaluate.py)
      - seed
      - device
      - ipl
      - eval
      - video
    outs:
      - data/policies/${item.source}-${item.target}-${item.column.labels}-ipl
    metrics:
      - reports/eval/${item.source}-${item.target}-${item.column.labels}-ipl.json:
          cache: false
    plots:
      - reports/curves/${item.source}-${item.target}-${item.column.labels}-ipl.tsv:
          cache: false
          x: step
          y: success_mean

  ipl-run:              # ipl-run@<run>: the same for an extra cell of `ipl_runs`
    foreach: ${ipl_runs}
    do:
      cmd: >-
        pearl ipl --labels data/labels/${item.source}-${item.target}-${item.labels}.zarr
        --target data/target/${item.target}.zarr --num-seeds ${item.seeds}
        --out data/policies/${key} --curves reports/curves/${key}.tsv
        && pearl evaluate --policy data/policies/${key} --out reports/eval/${key}.json --video reports/videos/${key}.gif
      deps:
        - data/labels/${item.source}-${item.target}-${item.labels}.zarr
        - data/target/${item.target}.zarr
        - stages/__init__.py
        - stages/cli.py         # the `pearl` entry point: its start-up callback runs before every command
        - stages/common.py
        - pipeline/__init__.py
        - pipeline/atomic.py
        - pipeline/artifacts.py
        - pipeline/config.py  # validates params.yaml, checking task names with pipeline/suites
        - pipeline/schema.py
        - pipeline/labels/__init__.py
        - pipeline/labels/registry.py  # the label methods' params groups (config reads them)
        - pipeline/envs
        - pipeline/suites   # the task suites: any file in it (a new suite needs no edit here)
        - stages/ipl.py
        - stages/evaluate.py
        - pipeline/rl/updates.py
        - pipeline/runners/__init__.py  # the stage runners (pipeline/runners): the stage's IO and orchestration
        - pipeline/runners/evaluate.py
        - pipeline/runners/ipl.py
        - pipeline/runners/policy_folder.py
        - pipeline/not_applicable.py
        - pipeline/reward   # the segment pairs of a label set (pipeline.reward.train)
        - pipeline/scaling.py  # the reward-scaling rule (relabelling and ground truth)
        - pipeline/evaluate.py
        - pipeline/env_workers.py  # evaluation's environment worker processes
        - pipeline/rl/__init__.py
        - pipeline/rl/ipl.py
        - pipeline/rl/iql.py
        - pipeline/rl/nets.py
        - pipeline/malloc.py   # glibc malloc tuning (each update re-allocates its activations)
        - pipeline/video.py
      params:
        - iql.threads  # evaluation's torch threads (pipeline/runners/evaluate.py)
        - seed
        - device
        - ipl
        - eval
        - video
      outs:
        - data/policies/${key}
      metrics:
        - reports/eval/${key}.json:
            cache: false
      plots:
        - reports/curves/${key}.tsv:
            cache: false
            x: step
            y: success_mean

  task-similarity:      # task similarity of every source x target pair vs its CPA accuracy (paper App. F.1)
    cmd: >-
      pearl task-similarity --stores-dir data --labels-dir reports/labels
      --out reports/task_similarity.json --markdown reports/task_similarity.md
    deps:
      - data/source
      - data/target
      - reports/labels
      - stages/__init__.py
      - stages/cli.py       # the `pearl` entry point: its start-up callback runs before every command
      - stages/common.py
      - pipeline/__init__.py
      - pipeline/atomic.py
      - pipeline/artifacts.py
      - pipeline/config.py  # validates params.yaml, checking task names with pipeline/suites
      - pipeline/schema.py
      - pipeline/labels/__init__.py
      - pipeline/labels/registry.py  # the label methods' params groups (config reads them)
      - pipeline/envs
      - pipeline/suites   # the task suites: any file in it (a new suite needs no edit here)
      - stages/task_similarity.py
      - pipeline/runners/__init__.py  # the stage runners (pipeline/runners): the stage's IO and orchestration
      - pipeline/runners/task_similarity.py
      - pipeline/task_similarity.py
    params:
      - seed
      - sources
      - targets
      - task_similarity
    metrics:
      - reports/task_similarity.json:
          cache: false
    outs:
      - reports/task_similarity.md:
          cache: false

  report:               # reports/results.{md,json}: Table 1 layout, ours beside the paper's; intervals over seeds
    cmd: pearl report --out reports/results.md --json reports/results.json
    deps:
      - reports/eval      # success, and the video links
      - reports/rewards   # reward-model oracle accuracy, for the Spearman line
      - reports/labels
      - reports/curves    # the learning-curve plot
      - reports/task_similarity.md
      - reports/paper_results.json
      - stages/__init__.py
      - stages/cli.py       # the `pearl` entry point: its start-up callback runs before every command
      - stages/common.py
      - pipeline/__init__.py
      - pipeline/atomic.py
      - pipeline/artifacts.py
      - pipeline/config.py  # validates params.yaml, checking task names with pipeline/suites
      - pipeline/schema.py
      - pipeline/labels/__init__.py
      - pipeline/labels/registry.py  # the label methods' params groups (config reads them)
      - pipeline/reward/__init__.py
      - pipeline/reward/registry.py  # the reward kinds' column names
      - pipeline/envs
      - pipeline/suites   # the task suites: any file in it (a new suite needs no edit here)
      - stages/report.py
      - pipeline/runners/__init__.py  # the stage runners (pipeline/runners): the stage's IO and orchestration
      - pipeline/runners/report.py
      - pipeline/report.py
      - pipeline/stats.py   # the bootstrap intervals, IQM, P(improvement), Spearman
      - pipeline/labels       # the registry: each label method's kind and column name (it names every builder)
      - pipeline/collect/__init__.py
      - pipeline/collect/rollout.py
    params:
      - profile
      - sources
      - targets
      - labels.methods
      - columns
      - ipl_columns
      - runs
      - ipl_runs
      - eval.episodes
    outs:
      - reports/results.md:
          cache: false
      - reports/plots/learning_curves.png:
          cache: false
    metrics:
      - reports/results.json:
          cache: false
