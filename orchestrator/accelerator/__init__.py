"""The equilibrium accelerator: the relaxation (relax), the contact network's matrices
(network) and the incremental-energy minimisation (equilibrium)."""
from orchestrator.accelerator.relax import Accelerator, static_ratio

__all__ = ["Accelerator", "static_ratio"]
