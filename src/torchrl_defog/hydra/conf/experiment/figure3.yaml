# @package _global_
# The paper's Figure 3 on the project's datasets (RESULTS.md): the nine MuJoCo settings at the
# `base` budget x every registered method x three seeds, each run followed by its drop-rate sweep.
#   python -m torchrl_defog.hydra experiment=figure3 hydra/launcher=submitit_local hydra.sweeper.max_batch_size=2
#   python benchmarks/results.py --from outputs/figure3 --out outputs/figure3
hydra:
  mode: MULTIRUN
  sweep:
    dir: outputs/figure3
  sweeper:
    params:
      preset: glob(*-base)
      method: glob(*)
      seed: 0,1,2

replay_buffer:
  dataset_root: ${hydra:sweep.dir}/data
collect_missing: true
num_threads: 1
per_method:        # TD3+BC: 3000 critic updates, as benchmarks/results.py --td3bc-steps
  td3bc: [optim.steps=3000]
  td3bc_masked: [optim.steps=3000]
drop_sweep:
  enabled: true
  drop_rates: [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9]
  episodes: 10
  max_steps: 1000
