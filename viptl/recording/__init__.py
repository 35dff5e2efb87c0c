"""Recording what a run did, trial by trial (``logger=`` config group): Rerun, or nothing."""
