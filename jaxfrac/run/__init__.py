"""What users call: options and their validation, ``simulate``, ``run_ensemble`` (lanes,
refills, progress, checkpoints, signals), forward sensitivities and reverse mode. Imports the
engine, methods and physics layers."""
