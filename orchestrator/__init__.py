"""FEM–DEM push-bending orchestrator. Units everywhere: SI (m, kg, s, N, Pa).

The command line (``python3 -m orchestrator``) validates the case in this process and
runs the solvers in a child process (:mod:`orchestrator.worker`), so that a LIGGGHTS
``ERROR`` (which calls ``exit``) or a crash comes back as a message; see
:mod:`orchestrator.supervisor`. Nothing imported here may initialise MPI.
"""
