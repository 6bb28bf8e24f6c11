# submitit_local for DeFog grids on this machine: one process per run; how many run at once is
# hydra.sweeper.max_batch_size (e.g. 2 on 2 cores). Runs of the paper-size presets take longer
# than submitit's default hour, hence a day here.
defaults:
  - submitit_local

timeout_min: 1440
