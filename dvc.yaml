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
    cmd: pearl target ${item.task} --out data/target/${item.task}.zarr
    deps:
      - pipeline/collect/scripted.py
      - pipeline/collect/rollout.py
      - pipeline/envs/metaworld.py
      - pipeline/artifacts.py
    params:
      - seed
      - target
    outs:
      - data/target/${item.task}.zarr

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
