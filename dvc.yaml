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
