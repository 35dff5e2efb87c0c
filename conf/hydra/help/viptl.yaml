# `python run.py --help`
app_name: viptl
header: |
  viptl: learn a periodic manipulation skill (wiping, rope winding, stirring) from one video.

  Usage:  python run.py [group=option ...] [key=value ...]
          python run.py -m seed=0,1,2            (a sweep: one run folder per job)
footer: |
  Examples:
    python run.py                                  (wiping, keypoint objective, viptl, 50 trials)
    python run.py task=rope optimizer=turbo -m seed=0,1,2
    python run.py -m experiment=paper_sim          (3 tasks x 8 methods x seeds 0-2 = 72 runs)
    python run.py optimizer=bo objective=trajectory trials=20
    python run.py optimizer=viptl_paper policy=rdmp_paper objective=keypoint_paper
                                                   (the paper's configuration)
    python run.py optimizer=random -m seed=0,1,2
    python run.py -m task=wiping,rope seed=0,1 hydra/launcher=joblib   (jobs in parallel processes)
    python run.py -m experiment=paper_sim hydra/launcher=slurm hydra.launcher.partition=<p>
    python run.py logger=none                      (no Rerun recording)

  An interrupted run (Ctrl-C, SIGTERM, a kill) or one to extend:
    python run.py resume=<run dir> [trials=80]     (continues from the next trial, exactly as if never stopped)
    python run.py -m <the sweep> hydra.sweep.dir=<multirun dir> resume=true   (every unfinished job of a sweep)

  After a run:
    rerun <run dir>/recording*.rrd                 (every trial in the Rerun viewer; a resume adds a segment)
    python -m viptl.cli.report <outputs or multirun dir>   (figures and tables over all runs below it)
    python -m viptl.cli.replay <run dir> periods=6 amplitude=1.5 speed=0.5

  Each run writes config.yaml, run.json, trials.csv, summary.json, best_policy.npz and recording.rrd under outputs/
  (docs/run_folder.md; every page: README.md).
  Use --hydra-help for Hydra's own options; --cfg job prints the composed config.
template: |
  ${hydra.help.header}
  == Config groups (choose one option each: group=option) ==
  $APP_CONFIG_GROUPS
  (schema/* are the typed schemas behind the options above; they are not options themselves.)

  == Config (override any key: key=value) ==
  $CONFIG
  ${hydra.help.footer}
