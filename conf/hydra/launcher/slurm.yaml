# viptl's Slurm preset: the submitit_slurm launcher with settings for one viptl run per job.
#   python run.py -m experiment=paper_sim hydra/launcher=slurm hydra.launcher.partition=<your partition>
# Any key of the plugin can be overridden the same way (account, qos, constraint, mem_gb, ...).
defaults:
  - submitit_slurm
  - _self_

partition: null      # null: the cluster's default partition
timeout_min: 180     # a 50-trial run with its first keypoint training takes ~20 min on 2 cores
cpus_per_task: 2     # each run sets torch to this many threads (threads=null)
mem_gb: 8
array_parallelism: 36  # jobs of the sweep running at once (experiment=paper_sim has 72: half of them at a time)
