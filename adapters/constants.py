"""Constants of the LIGGGHTS set-up shared by the binding's users; imports nothing (the
command line reads them without starting MPI)."""

# LIGGGHTS atom types (ligghts_inputs/setup.in): the balls, the walls, and the
# frictionless symmetry plane of a half model (the wall named SYMMETRY_WALL).
BALL, WALL, SYMMETRY = 1, 2, 3
SYMMETRY_WALL = "symmetry"
# A ball at height z < r meets its mirror image with overlap 2r − 2z, twice the wall
# overlap r − z: the symmetry plane has twice the ball stiffness.
SYMMETRY_STIFFNESS = 2.0
