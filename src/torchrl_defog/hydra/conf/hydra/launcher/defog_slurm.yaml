# submitit_slurm for DeFog grids: one job per run, one CPU each (the runs use one thread), a day at
# most; set your partition / account (hydra.launcher.partition=...). A run killed by the time limit
# or preempted continues from its checkpoint when the same command is run again.
defaults:
  - submitit_slurm

cpus_per_task: 1
tasks_per_node: 1
nodes: 1
mem_gb: 8
timeout_min: 1440
array_parallelism: 64
partition: null
# a job stopped by the time limit is requeued (up to 3 times) and continues from the run's checkpoint
max_num_timeout: 3
