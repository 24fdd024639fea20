# PEARL DAG. Matrix axes come from params.yaml (flat lists); every stage lists exactly the params
# it reads, so `dvc exp run -S key=value` reruns only what depends on that key.
stages:
  source:
    matrix:
      task: ${sources}
    cmd: pearl source ${item.task} --out data/source/${item.task}.zarr
    deps:
      - pipeline/collect/source.py
      - pipeline/collect/rollout.py
      - pipeline/envs/metaworld.py
      - pipeline/labels/teacher.py
      - pipeline/artifacts.py
      - pipeline/envs/robomimic.py          # Robomimic sources (issue 7)
      - pipeline/collect/robomimic_source.py
      - pipeline/collect/robomimic_mh.py
      - pipeline/collect/robomimic_hdf5.py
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
      - pipeline/collect/scripted.py
      - pipeline/collect/rollout.py
      - pipeline/collect/pebble.py
      - pipeline/collect/pebble_reward.py
      - pipeline/collect/pebble_curve.py
      - pipeline/rl/sac.py
      - pipeline/envs/metaworld.py
      - pipeline/labels/teacher.py
      - pipeline/artifacts.py
      - pipeline/envs/robomimic.py          # Robomimic targets (issue 7)
      - pipeline/collect/robomimic_mh.py
      - pipeline/collect/robomimic_hdf5.py
    params:
      - seed
      - device            # PEBBLE trains on it
      - target
      - sac               # read by the pebble collector only
      - robomimic         # read for Robomimic tasks only
    outs:
      - data/target/${item.task}.zarr
    plots:                # PEBBLE learning curve (header only with the scripted collector)
      - reports/pebble/${item.task}.tsv:
          cache: false
          x: step
          y: success_rate

  labels:               # labels@<source>-<target>-<method>: scripted | similarity | cpa | cpa_fused | noisy | mixed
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
      - data/source/${item.source}.zarr
      - data/target/${item.target}.zarr
      - pipeline/labels/cpa.py
      - pipeline/labels/gw.py
      - pipeline/labels/similarity.py
      - pipeline/labels/noisy.py
      - pipeline/labels/mix.py
      - pipeline/labels/methods.py
      - pipeline/labels/metrics.py
      - pipeline/labels/teacher.py
      - pipeline/artifacts.py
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

  reward:               # reward@<run>: PT | RPT | PT+Semi for all seeds of a run, batched; relabels the target
    foreach: ${runs}    # runs in params.yaml; the model's own group (pt, rpt, pt_semi) is tracked by its runs only
    do:
      cmd: >-
        pearl reward --labels data/labels/${item.source}-${item.target}-${item.labels}.zarr
        --target data/target/${item.target}.zarr --model ${item.reward} --seeds ${item.seeds}
        --out data/rewards/${key} --metrics reports/rewards/${key}.json
      deps:
        - data/labels/${item.source}-${item.target}-${item.labels}.zarr
        - data/target/${item.target}.zarr
        - pipeline/reward/__init__.py
        - pipeline/reward/transformer.py
        - pipeline/reward/train.py
        - pipeline/reward/losses.py
        - pipeline/reward/relabel.py
        - pipeline/artifacts.py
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

  policy:               # policy@<run>: IQL on the run's relabelled rewards, all seeds batched
    foreach: ${runs}
    do:
      cmd: >-
        pearl policy --target data/target/${item.target}.zarr --rewards data/rewards/${key}/rewards.zarr
        --out data/policies/${key} --curves reports/curves/${key}.tsv
      deps:
        - data/target/${item.target}.zarr
        - data/rewards/${key}
        - pipeline/rl/iql.py
        - pipeline/rl/nets.py
        - pipeline/evaluate.py
        - pipeline/artifacts.py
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

  evaluate:             # evaluate@<run>: success over eval.episodes seeded episodes per seed, and a video
    foreach: ${runs}
    do:
      cmd: pearl evaluate --policy data/policies/${key} --out reports/eval/${key}.json --video reports/videos/${key}.gif
      deps:
        - data/policies/${key}
        - pipeline/evaluate.py
        - pipeline/video.py
      params:
        - device
        - eval
        - video
      metrics:          # the video (if video.enabled) is written beside, untracked
        - reports/eval/${key}.json:
            cache: false

  control:              # control@<target>: IQL on a constant reward (no preference information at all)
    matrix:
      target: ${targets}
    cmd: >-
      pearl policy --target data/target/${item.target}.zarr --rewards constant --num-seeds ${control.seeds}
      --out data/policies/control-${item.target} --curves reports/curves/control-${item.target}.tsv
      && pearl evaluate --policy data/policies/control-${item.target} --out reports/eval/control-${item.target}.json
      --video reports/videos/control-${item.target}.gif
    deps:
      - data/target/${item.target}.zarr
      - pipeline/rl/iql.py
      - pipeline/rl/nets.py
      - pipeline/evaluate.py
      - pipeline/video.py
    params:
      - seed
      - device
      - control
      - iql
      - eval
      - video
    outs:
      - data/policies/control-${item.target}
    metrics:
      - reports/eval/control-${item.target}.json:
          cache: false
    plots:
      - reports/curves/control-${item.target}.tsv:
          cache: false
          x: step
          y: success_mean

  ipl:                  # ipl@<run>: IPL straight from the label set (no reward model), then its evaluation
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
        - pipeline/rl/ipl.py
        - pipeline/rl/iql.py
        - pipeline/rl/nets.py
        - pipeline/evaluate.py
        - pipeline/video.py
        - pipeline/artifacts.py
      params:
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

  similarity:           # task similarity of every source x target pair vs its CPA accuracy (paper App. F.1)
    cmd: >-
      pearl similarity --stores-dir data --labels-dir reports/labels
      --out reports/similarity.json --markdown reports/similarity.md
    deps:
      - data/source
      - data/target
      - reports/labels
      - pipeline/similarity.py
      - stages/similarity.py
      - pipeline/artifacts.py
    params:
      - seed
      - sources
      - targets
      - similarity
    metrics:
      - reports/similarity.json:
          cache: false
    outs:
      - reports/similarity.md:
          cache: false

  report:               # reports/results.md: Table 1 layout, ours beside the paper's
    cmd: pearl report --out reports/results.md
    deps:
      - reports/eval
      - reports/labels
      - reports/similarity.md
      - reports/paper_results.json
      - pipeline/report.py
    params:
      - runs
      - ipl_runs
      - eval.episodes
    outs:
      - reports/results.md:
          cache: false
      - reports/plots/learning_curves.png:
          cache: false
