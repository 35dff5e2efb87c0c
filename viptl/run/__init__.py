"""The run pipeline: the config schemas, assembling the components, the trial loop, the run folder, resume and
failures."""
