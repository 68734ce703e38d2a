"""Adapters between the orchestrator and the solvers: the LIGGGHTS binding and the DEM adapter."""
