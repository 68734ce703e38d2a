"""Adapters between the orchestrator and the solvers: the LIGGGHTS binding (liggghts), the DEM
adapter (dem) and the FEM adapter (fem)."""
