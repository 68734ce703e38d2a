"""DEM adapter: LIGGGHTS as the orchestrator sees it.

A few verbs over :class:`adapters.liggghts.Liggghts`: run a template, read the pair and
wall contact lists, read and write particle state, swap a wall mesh. Units are SI
(m, kg, s, N), the unit system of the whole tool.

Contact lists come from ``compute pair/gran/local`` and ``compute wall/gran/local``.
The C API does not give their row count. In serial it is recovered exactly as
``sum/ave`` of an id column (``compute reduce``); under MPI each rank holds an unknown
share of the rows, so the tables are written by ``dump local`` at full precision and
read back on every rank. Both routes are tested against each other. Either way the
tables are refreshed by a ``run 0`` first (see :meth:`Dem.contacts`).
"""
from __future__ import annotations

import os
import tempfile
import time
from dataclasses import dataclass, fields
from functools import partialmethod
from pathlib import Path
from string import Template

import numpy as np

from adapters.constants import BALL, SYMMETRY, SYMMETRY_STIFFNESS, SYMMETRY_WALL, WALL
from adapters.liggghts import Liggghts

# ORCHESTRATOR_TEMPLATES points at another template folder (tests inject faults this way).
TEMPLATES = Path(os.environ.get("ORCHESTRATOR_TEMPLATES",
                                Path(__file__).resolve().parent.parent / "ligghts_inputs"))

# Column layout of the local computes for the keywords requested below; the order is
# fixed by LIGGGHTS (pos, vel, id, force, force_normal, force_tangential, ..., delta).
PAIR_KEYWORDS = "pos id force force_normal force_tangential delta"
PAIR_COLUMNS = {"xi": slice(0, 3), "xj": slice(3, 6), "ids": slice(6, 8), "periodic": 8,
                "force": slice(9, 12), "force_normal": slice(12, 15),
                "force_tangential": slice(15, 18), "overlap": 18}
PAIR_NCOLS = 19
WALL_KEYWORDS = "pos id force force_normal force_tangential delta"
WALL_COLUMNS = {"point": slice(0, 3), "x": slice(3, 6), "mesh": 6, "triangle": 7, "particle": 8,
                "force": slice(9, 12), "force_normal": slice(12, 15),
                "force_tangential": slice(15, 18), "overlap": 18}
WALL_NCOLS = 19



def type_matrix(ball: float, wall: float, symmetry: float) -> str:
    """A contact property by type pair, as ``peratomtypepair`` wants it: "3" and the
    row-major 3 × 3 values. ``ball`` between balls, ``wall`` between a ball and a wall,
    ``symmetry`` between a ball and the symmetry plane; pairs without a ball never
    touch and take ``wall``."""
    s = symmetry
    values = [ball, wall, s, wall, wall, wall, s, wall, wall]
    return "3 " + " ".join(repr(float(v)) for v in values)


def damping_properties(gamma: float, gamma_wall: float) -> dict[str, str]:
    """setup.in's normal and tangential damping (1/s) by type pair: normal damping
    ``gamma`` between balls, ``gamma_wall`` at walls, the symmetry plane as the mirror
    pair; no tangential dashpot anywhere. LIGGGHTS' tangential dashpot (gammat, hooke
    with tangential history) feeds energy into a pressed frictional filler: in
    elbow-small's pressed bed with gammat = gamman the unbalanced ratio held at 3.9 %
    and the kinetic energy at 3e-6 J for 20 ms with every wall still (9e-4 J at
    μ = 0.5); with gammat = 0 the same state fell to a ratio of 6e-5 in 1.9 ms."""
    return {"gamman": type_matrix(gamma, gamma_wall, gamma), "gammat": type_matrix(0.0, 0.0, 0.0)}


def contact_properties(kn: float, kt: float, gamma: float, gamma_wall: float, friction: float,
                       wall_friction: float) -> dict[str, str]:
    """setup.in's contact properties by type pair (kn, kt N/m; damping 1/s; friction):
    walls take the balls' stiffness, the symmetry plane is the mirror image
    (SYMMETRY_STIFFNESS × kn and kt, :func:`damping_properties`, no friction)."""
    return {"kn": type_matrix(kn, kn, SYMMETRY_STIFFNESS * kn), "kt": type_matrix(kt, kt, SYMMETRY_STIFFNESS * kt),
            **damping_properties(gamma, gamma_wall), "mu": type_matrix(friction, wall_friction, 0.0)}


def damping_commands(gamma: float, gamma_wall: float) -> str:
    """LIGGGHTS commands that reset the damping of :func:`damping_properties` (the
    accelerator switches it off and on)."""
    ids = {"gamman": "m_gn", "gammat": "m_gt"}
    return "\n".join(f"fix {ids[name]} all property/global {name} peratomtypepair {m}"
                      for name, m in damping_properties(gamma, gamma_wall).items())


def new_box(xlo: float, xhi: float, ylo: float, yhi: float, zlo: float, zhi: float) -> str:
    """setup.in's ``box``: an empty box with the three atom types (m)."""
    return (f"region          domain block {xlo!r} {xhi!r} {ylo!r} {yhi!r} {zlo!r} {zhi!r} units box\n"
            "create_box      3 domain")


def from_restart(path: Path) -> str:
    """setup.in's ``box``: the state :meth:`Dem.write_restart` saved (atoms, their pair
    and wall contact histories, the wall meshes' nodes, the step)."""
    return f"read_restart    {Path(path)}"


class DeckTemplate(Template):
    """LIGGGHTS input templates use ``@{name}``: ``${name}`` is LIGGGHTS' own syntax."""
    delimiter = "@"


def render(name: str, **values) -> str:
    """The template ``ligghts_inputs/<name>`` with ``@{key}`` replaced by ``values``."""
    return DeckTemplate((TEMPLATES / name).read_text()).substitute(values)


@dataclass
class PairContacts:
    """Particle–particle contacts. ``force`` acts on particle ``i``; ``normal`` points i → j."""
    i: np.ndarray
    j: np.ndarray
    xi: np.ndarray
    xj: np.ndarray
    overlap: np.ndarray
    force: np.ndarray
    force_normal: np.ndarray
    force_tangential: np.ndarray

    @property
    def branch(self) -> np.ndarray:
        return self.xj - self.xi

    @property
    def normal(self) -> np.ndarray:
        b = self.branch
        return b / np.linalg.norm(b, axis=1, keepdims=True)

    def __len__(self):
        return len(self.i)


@dataclass
class WallContacts:
    """Particle–wall contacts. ``force`` acts on the particle; ``point`` is on the wall."""
    mesh: np.ndarray
    triangle: np.ndarray
    particle: np.ndarray
    x: np.ndarray
    point: np.ndarray
    overlap: np.ndarray
    force: np.ndarray
    force_normal: np.ndarray
    force_tangential: np.ndarray

    def __len__(self):
        return len(self.particle)


def _pair_contacts(t: np.ndarray) -> PairContacts:
    c = PAIR_COLUMNS
    ids = t[:, c["ids"]].astype(np.int64)
    return PairContacts(ids[:, 0], ids[:, 1], t[:, c["xi"]], t[:, c["xj"]], t[:, c["overlap"]],
                        t[:, c["force"]], t[:, c["force_normal"]], t[:, c["force_tangential"]])


def _wall_contacts(t: np.ndarray) -> WallContacts:
    c = WALL_COLUMNS
    as_int = lambda k: t[:, c[k]].astype(np.int64)  # noqa: E731
    return WallContacts(as_int("mesh"), as_int("triangle"), as_int("particle"), t[:, c["x"]],
                        t[:, c["point"]], t[:, c["overlap"]], t[:, c["force"]],
                        t[:, c["force_normal"]], t[:, c["force_tangential"]])


class Dem:
    """LIGGGHTS with named wall meshes and contact-list access.

    ``walls`` maps a wall name to its STL path; the wall's mesh index in
    ``compute wall/gran/local`` is its position in that order. The wall named
    SYMMETRY_WALL has atom type SYMMETRY, every other one WALL.
    """

    PAIR, WALL = "cpl", "cwl"

    def __init__(self, lmp: Liggghts, wall_model: str, workdir: Path, wall_keywords: str = ""):
        self.lmp = lmp
        self.wall_model = wall_model
        self.wall_keywords = wall_keywords
        self.workdir = Path(workdir)
        self.walls: dict[str, Path] = {}
        self.route = "memory" if lmp.comm.size == 1 else "dump"
        self.run_time = 0.0
        self.cylinder: tuple[str, float, float] | None = None   # a smooth bore's name, radius (m), kn (N/m)
        self._drag = 0.0                     # kg/s of ``fix viscous`` (0: none)
        self._moving: set[str] = set()       # walls with a translation fix (:meth:`translate_wall`)

    # --- setup -------------------------------------------------------------------

    def run_template(self, name: str, **values):
        self.lmp.commands(render(name, **values))

    def define_pair_computes(self):
        """The pair contact compute; call once, after ``pair_style``."""
        self.lmp.commands(f"compute {self.PAIR} all pair/gran/local {PAIR_KEYWORDS}\n"
                          f"compute {self.PAIR}_s all reduce sum c_{self.PAIR}[7]\n"
                          f"compute {self.PAIR}_a all reduce ave c_{self.PAIR}[7]")

    def set_walls(self, walls: dict[str, Path]):
        """Define (or redefine) every wall mesh, the wall fix and the wall compute.

        Particles, their velocities and the pair contact history are kept; the
        particle–wall contact history is dropped (LIGGGHTS cannot keep it across a
        re-import, see the library facts note).
        """
        self._drop_walls()
        self.walls = {k: Path(v) for k, v in walls.items()}
        lines = [f"fix wall_{k} all mesh/surface/stress file {p} type {SYMMETRY if k == SYMMETRY_WALL else WALL} "
                 f"stress on" for k, p in self.walls.items()]
        lines.append(f"fix walls all wall/gran {self.wall_model} mesh n_meshes {len(self.walls)} "
                     f"meshes {' '.join('wall_' + k for k in self.walls)} {self.wall_keywords}")
        self.lmp.commands("\n".join(lines))
        # LIGGGHTS refuses a wall/gran/local compute defined after step 0, so the step
        # counter is set to 0 for the definition and restored after it.
        step = int(self.lmp.variable("step"))
        self.lmp.commands(f"reset_timestep 0\n"
                          f"compute {self.WALL} all wall/gran/local {WALL_KEYWORDS}\n"
                          f"compute {self.WALL}_s all reduce sum c_{self.WALL}[9]\n"
                          f"compute {self.WALL}_a all reduce ave c_{self.WALL}[9]\n"
                          f"reset_timestep {step}")

    def _drop_walls(self):
        if not self.walls:
            return
        self.lmp.commands("\n".join(f"unfix move_{k}" for k in sorted(self._moving)))
        self._moving.clear()
        self.lmp.commands(f"uncompute {self.WALL}_a\nuncompute {self.WALL}_s\nuncompute {self.WALL}\n"
                          "unfix walls\n" + "\n".join(f"unfix wall_{k}" for k in self.walls))

    def translate_wall(self, name: str, velocity: float, steps: int):
        """Move wall ``name`` along x at ``velocity`` (m/s) for ``steps`` time steps, then
        hold it. One move/mesh fix per wall, its velocity a variable set to 0 while the
        wall rests (a removed move/mesh fix would leave the wall's velocity behind); a
        redefinition of the walls (:meth:`set_walls`) drops it."""
        if name not in self._moving:
            self.lmp.commands(f"variable {name}_vx equal 0\nvariable zero equal 0\n"
                              f"fix move_{name} all move/mesh mesh wall_{name} linear/variable v_{name}_vx v_zero v_zero")
            self._moving.add(name)
        self.lmp.command(f"variable {name}_vx equal {velocity!r}")
        self.run(steps)
        self.lmp.command(f"variable {name}_vx equal 0")

    def set_drag(self, drag: float):
        """A global drag F = −drag·v on every ball (kg/s, ``fix viscous``); 0: none."""
        if drag > 0:
            self.lmp.command(f"fix viscous all viscous {drag!r}")
        elif self._drag > 0:
            self.lmp.command("unfix viscous")
        self._drag = drag

    def set_damping(self, gamma: float, gamma_wall: float, drag: float):
        """Contact damping (1/s, :func:`damping_properties`) and the global drag (kg/s)."""
        self.lmp.commands(damping_commands(gamma, gamma_wall))
        self.set_drag(drag)

    def add_balls(self, x: np.ndarray, diameter: float, density: float):
        """Balls of ``diameter`` (m) and ``density`` (kg/m³) at the centres ``x`` (n, 3) m,
        at rest; raises RuntimeError if LIGGGHTS creates fewer."""
        self.lmp.commands("\n".join(f"create_atoms {BALL} single {p[0]!r} {p[1]!r} {p[2]!r} units box" for p in x))
        if self.lmp.natoms != len(x):
            raise RuntimeError(f"LIGGGHTS created {self.lmp.natoms} of {len(x)} balls")
        self.set_size(diameter, density)

    def set_size(self, diameter: float, density: float):
        """Every ball's diameter (m), its mass from ``density`` (kg/m³)."""
        self.lmp.command(f"set group all diameter {diameter!r} density {density!r}")

    def swap_mesh(self, name: str, stl: Path):
        """Replace one wall's mesh by a new STL file, keeping the particles."""
        walls = dict(self.walls)
        walls[name] = Path(stl)
        self.set_walls(walls)

    def set_cylinder(self, name: str, radius: float, kn: float):
        """A smooth, frictionless bore named ``name``: LIGGGHTS' primitive cylinder about
        the x axis of ``radius`` (m), the balls inside. LIGGGHTS lists mesh contacts only,
        so :meth:`contacts` adds this wall's from the balls' positions: a normal spring of
        ``kn`` (N/m) on each overlap (at rest, the force LIGGGHTS applies)."""
        if self.cylinder is not None:
            self.lmp.command("unfix bore")
        self.lmp.command(f"fix bore all wall/gran {self.wall_model} primitive type {WALL} xcylinder {radius!r} 0.0 0.0 "
                         f"{self.wall_keywords}")
        self.cylinder = (name, float(radius), float(kn))

    def wall_index(self, name: str) -> int:
        """The wall's index in the wall contacts' ``mesh`` (a smooth bore's follows the meshes)."""
        if self.cylinder is not None and name == self.cylinder[0]:
            return len(self.walls)
        return list(self.walls).index(name)

    def cylinder_contacts(self) -> WallContacts:
        """The balls' contacts with the smooth bore (:meth:`set_cylinder`) at their present
        positions and radii; the force on the ball is −kn δ along the outward radial."""
        _, radius, kn = self.cylinder
        x, r = self.positions(), self.radii()
        rho = np.hypot(x[:, 1], x[:, 2])
        overlap = r - (radius - rho)
        on = np.flatnonzero(overlap > 0)
        out = np.zeros((len(on), 3))
        out[:, 1:] = x[on, 1:] / rho[on, None]
        point = x[on] + out * (radius - rho[on])[:, None]
        force = -kn * overlap[on, None] * out
        return WallContacts(np.full(len(on), len(self.walls)), np.full(len(on), -1), on + 1, x[on], point, overlap[on],
                            force, force, np.zeros_like(force))

    def write_restart(self, path: Path):
        """LIGGGHTS' own restart file of the present state (read back by :func:`from_restart`)."""
        self.lmp.command(f"write_restart {Path(path)}")

    # --- state -------------------------------------------------------------------

    def _timed(self, commands: str):
        """Run LIGGGHTS commands, adding the time spent to ``run_time`` (s)."""
        t = time.perf_counter()
        self.lmp.commands(commands)
        self.run_time += time.perf_counter() - t

    def run(self, steps: int):
        """Advance ``steps`` LIGGGHTS time steps."""
        self._timed(f"run {int(steps)}")

    def refresh(self):
        """``run 0``: forces and contact lists for the present positions."""
        self._timed("run 0 post no")

    def _gather(self, name: str, cols: int) -> np.ndarray:
        """Every ball's per-atom ``name`` ordered by id: (natoms, cols), (natoms,) for one column."""
        values = self.lmp.gather(name, cols)
        return values[:, 0] if cols == 1 else values

    def _scatter(self, name: str, values: np.ndarray):
        self.lmp.scatter(name, values)

    # Per-atom state of every ball, ordered by id, in SI; forces and torques as of the last run.
    positions = partialmethod(_gather, "x", 3)                   # (natoms, 3) m
    set_positions = partialmethod(_scatter, "x")
    velocities = partialmethod(_gather, "v", 3)                  # (natoms, 3) m/s
    set_velocities = partialmethod(_scatter, "v")
    angular_velocities = partialmethod(_gather, "omega", 3)      # (natoms, 3) rad/s
    set_angular_velocities = partialmethod(_scatter, "omega")
    net_forces = partialmethod(_gather, "f", 3)                  # (natoms, 3) N, gravity and walls included
    torques = partialmethod(_gather, "torque", 3)                # (natoms, 3) N m
    masses = partialmethod(_gather, "rmass", 1)                  # (natoms,) kg
    radii = partialmethod(_gather, "radius", 1)                  # (natoms,) m
    set_radii = partialmethod(_scatter, "radius")                # the masses are left as they are

    def kinetic_energy(self) -> float:
        """Translational kinetic energy of the balls (J), as of the last run."""
        return self.lmp.compute_scalar("ke")

    # --- contact lists -----------------------------------------------------------

    def _count(self, cid: str) -> int:
        total = self.lmp.compute_scalar(cid + "_s")
        return 0 if total == 0 else int(round(total / self.lmp.compute_scalar(cid + "_a")))

    def _dump_tables(self, specs: list[tuple[str, int]]) -> list[np.ndarray]:
        """Local compute tables written by ``dump local`` in one ``run 0``, read on rank 0."""
        comm = self.lmp.comm
        paths = [None] * len(specs)
        if comm.rank == 0:
            for k, (cid, _) in enumerate(specs):
                fd, paths[k] = tempfile.mkstemp(prefix=f"{cid}.", suffix=".dump", dir=self.workdir)
                os.close(fd)
        paths = comm.bcast(paths, root=0)
        lines = []
        for k, ((cid, ncols), path) in enumerate(zip(specs, paths)):
            cols = " ".join(f"c_{cid}[{c + 1}]" for c in range(ncols))
            fmt = " ".join(["%.17g"] * ncols)
            lines += [f"dump cdump{k} all local 1 {path} {cols}", f'dump_modify cdump{k} format "{fmt}"']
        lines.append("run 0 post no")
        lines += [f"undump cdump{k}" for k in range(len(specs))]
        self._timed("\n".join(lines))
        tables = None
        if comm.rank == 0:
            tables = []
            for (_, ncols), path in zip(specs, paths):
                text = Path(path).read_text().splitlines()
                n = int(text[3])
                tables.append(np.loadtxt(text[9:9 + n], ndmin=2).reshape(n, ncols))
                os.unlink(path)
        return comm.bcast(tables, root=0)

    def contacts(self, route: str | None = None) -> tuple[PairContacts, WallContacts]:
        """Pair and wall contacts of the present positions, after one ``run 0``.

        The ``run 0`` is needed: after a ``run N`` LIGGGHTS' local computes still hold
        the contacts of that run's first step, not of its last. It also recomputes the
        net forces, so :meth:`net_forces` afterwards is consistent with the contacts.
        """
        specs = [(self.PAIR, PAIR_NCOLS), (self.WALL, WALL_NCOLS)]
        if (route or self.route) == "memory":
            self.refresh()
            tables = [self.lmp.compute_local_array(cid, self._count(cid), ncols) for cid, ncols in specs]
        else:
            tables = self._dump_tables(specs)
        walls = _wall_contacts(tables[1])
        if self.cylinder is not None:
            bore = self.cylinder_contacts()
            walls = WallContacts(*(np.concatenate([getattr(walls, f.name), getattr(bore, f.name)])
                                   for f in fields(WallContacts)))
        return _pair_contacts(tables[0]), walls

    def contact_counts(self) -> tuple[int, int]:
        """(pair, wall) contact counts of the present positions over all ranks, exact under MPI too."""
        self.refresh()
        bore = len(self.cylinder_contacts()) if self.cylinder is not None else 0
        return self._count(self.PAIR), (self._count(self.WALL) if self.walls else 0) + bore

    def wall_force(self, name: str, walls: WallContacts) -> np.ndarray:
        """Total force the particles exert on one wall (N), summed from its contacts."""
        return -walls.force[walls.mesh == self.wall_index(name)].sum(axis=0)


def unbalanced_ratio(net_force: np.ndarray, contact_forces: list[np.ndarray]) -> float:
    """YADE's ``unbalancedForce``: mean over particles of |net force| over mean |contact force|.

    ``net_force`` (n, 3) includes gravity and walls; ``contact_forces`` are (m_k, 3)
    arrays of pair and wall contact forces. 0 contacts and 0 net force give 0; contacts
    with no force give inf.
    """
    magnitudes = np.concatenate([np.linalg.norm(f, axis=1) for f in contact_forces] + [np.zeros(0)])
    mean_net = float(np.linalg.norm(net_force, axis=1).mean()) if len(net_force) else 0.0
    mean_contact = float(magnitudes.mean()) if len(magnitudes) else 0.0
    if mean_contact == 0.0:
        return 0.0 if mean_net == 0.0 else float("inf")
    return mean_net / mean_contact
