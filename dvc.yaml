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
    params:
      - seed
      - source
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
    params:
      - seed
      - device            # PEBBLE trains on it
      - target
      - sac               # read by the pebble collector only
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
    foreach:            # run = <source>-<target>-<label method>-<model>; `group` is the model's own params group
      faucet-close-window-open-scripted-pt: {source: faucet-close, target: window-open, method: scripted, model: pt, group: pt, seeds: 3}
      faucet-close-window-open-similarity-pt: {source: faucet-close, target: window-open, method: similarity, model: pt, group: pt, seeds: 3}
      faucet-close-window-open-cpa-pt: {source: faucet-close, target: window-open, method: cpa, model: pt, group: pt, seeds: 3}
      faucet-close-window-open-cpa-rpt: {source: faucet-close, target: window-open, method: cpa, model: rpt, group: rpt, seeds: 3}
    do:
      cmd: >-
        pearl reward --labels data/labels/${item.source}-${item.target}-${item.method}.zarr
        --target data/target/${item.target}.zarr --model ${item.model} --seeds ${item.seeds}
        --out data/rewards/${key} --metrics reports/rewards/${key}.json
      deps:
        - data/labels/${item.source}-${item.target}-${item.method}.zarr
        - data/target/${item.target}.zarr
        - pipeline/reward/__init__.py
        - pipeline/reward/transformer.py
        - pipeline/reward/train.py
        - pipeline/reward/losses.py
        - pipeline/reward/relabel.py
        - pipeline/artifacts.py
      params:           # PT runs track pt only; RPT adds rpt, PT+Semi adds semi (group: semi)
        - seed
        - device
        - pt
        - ${item.group}
      outs:
        - data/rewards/${key}
      metrics:
        - reports/rewards/${key}.json:
            cache: false
