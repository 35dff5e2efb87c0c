# viptl's root config. Choose one option per group on the command line, e.g.
#   python run.py task=wiping objective=trajectory optimizer=random seed=3 trials=20
defaults:
  - experiment_schema
  - task: wiping
  - backend: mujoco
  - policy: rdmp
  - objective: keypoint
  - optimizer: viptl
  - demo: human
  - play: random
  - perception: transporter
  - periodicity: selfsim
  - logger: rerun      # logger=none records nothing beyond trials.csv and summary.json
  - _self_
  - experiment: null   # a ready recipe (conf/experiment/), e.g. -m experiment=paper_sim
  - override hydra/help: viptl

seed: 0      # seeds the optimizer (numpy and torch); one run folder per seed in a -m sweep
trials: 50   # executions per run; the best one (by objective value) is what the run reports
threads: null  # torch CPU threads (GP fits, keypoints); set 1 per job when parallel jobs share cores
workers: null  # processes that share the episodes of missing play data (robot and human); null: one per core
resume: null   # continue an interrupted run: resume=<run folder>, or resume=true with hydra.sweep.dir=<multirun folder> for a sweep
max_consecutive_failures: 5  # failed trials (a diverged simulation, a NaN objective, an exception) in a row that a run tolerates

hydra:
  run:
    # resume=<run folder> writes into that folder (checked to be a run before anything is written)
    dir: ${viptl_run_dir:${resume},outputs/runs/${now:%Y-%m-%d_%H-%M-%S}_${hydra:runtime.choices.task}_${hydra:runtime.choices.optimizer}_seed${seed}}
  sweep:
    dir: outputs/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}_${hydra:runtime.choices.task}_${hydra:runtime.choices.optimizer}_seed${seed}
  # Hydra's record of the command (.hydra/): a resume adds its own beside the original (.hydra/resumed_<time>/)
  output_subdir: ${viptl_hydra_subdir:${resume}}
  job:
    chdir: false
