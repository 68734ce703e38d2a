"""Case files: TOML with units, validated into typed settings in SI (m, kg, s, N, Pa,
rad): the format (schema), its quantities (quantities) and its files (files)."""
from orchestrator.case.files import CaseError, dump_case, load_case, parse_case
from orchestrator.case.quantities import quantity
from orchestrator.case.schema import (SOFTENING_ELEMENT, SOFTENING_THROUGH, AcceleratorSettings, Case, Dem, Die, Fem,
                                      Limits, Load, Output, Particles, Tube, default_settings, max_balls,
                                      softening_resolution)

__all__ = ["SOFTENING_ELEMENT", "SOFTENING_THROUGH", "AcceleratorSettings", "Case", "CaseError", "Dem", "Die", "Fem",
           "Limits", "Load", "Output", "Particles", "Tube", "default_settings", "dump_case", "load_case", "max_balls",
           "parse_case", "quantity", "softening_resolution"]
