"""The orchestrator: the ``gather3d`` command line and the launching of runs."""
