"""Studies over the scenes and the solvers: compare, tradeoff and extremes (runs of
case variants, side by side), and the solver studies that run in the solver process:
command name → (module with ``main(argv)``, one line of help)."""

SOLVER_STUDIES = {
    "bench-accel": ("orchestrator.studies.bench", "the accelerator against tuned pure LIGGGHTS (long)"),
    "bench-solve": ("orchestrator.studies.solve_scaling", "the accelerator's network solve on the run's ranks "
                                                          "against each rank alone (mpirun)"),
    "validate-fem": ("orchestrator.studies.validate_fem", "the tube model against analytic solutions"),
    "perf-fem": ("orchestrator.studies.perf_fem", "time per Newton iteration of the tube (serial or mpirun)"),
    "push-bend": ("orchestrator.studies.push_bend", "the tube alone pushed into the die's bend"),
    "relax-study": ("orchestrator.studies.relaxation", "the filler against a still wall at each global drag"),
}
