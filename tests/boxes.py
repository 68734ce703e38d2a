"""Small LIGGGHTS set-ups in a box of planar walls, for the accelerator tests. Units SI."""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from mpi4py import MPI

from adapters.dem import Dem, contact_properties, new_box
from adapters.liggghts import Liggghts
from meshes.tube import TriMesh
from orchestrator.accelerator import Accelerator
from orchestrator.case import AcceleratorSettings
from orchestrator.contact import ContactModel

DENSITY = 7300.0


@dataclass
class Box:
    dem: Dem
    contact: ContactModel

    @property
    def timestep(self) -> float:
        return self.contact.timestep

    def accelerator(self, mode: str, **settings) -> Accelerator:
        """The accelerator with a case's [accelerator] ``settings`` (not validated: the tests
        probe settings beyond a case's allowed range, e.g. a trigger of 0.5)."""
        return Accelerator(self.dem, self.contact, AcceleratorSettings.construct(mode=mode, **settings),
                           say=lambda _: None)


def box_walls(size: np.ndarray, out: Path) -> dict[str, Path]:
    """Six inward-facing rectangular walls of the box [0, size] as STL files."""
    size = np.asarray(size, float)
    walls = {}
    for axis in range(3):
        u, v = np.zeros(3), np.zeros(3)
        u[(axis + 1) % 3], v[(axis + 2) % 3] = size[(axis + 1) % 3], size[(axis + 2) % 3]
        for side in (0, 1):
            o = np.zeros(3)
            o[axis] = side * size[axis]
            mesh = TriMesh(np.array([o, o + u, o + u + v, o + v]), np.array([[0, 1, 2], [0, 2, 3]]))
            walls[f"w{axis}{side}"] = out / f"w{axis}{side}.stl"
            if MPI.COMM_WORLD.rank == 0:
                mesh.oriented(size / 2).write_stl(walls[f"w{axis}{side}"])
    MPI.COMM_WORLD.Barrier()
    return walls


def open_box(out: Path, size, x: np.ndarray, radius: float, kn: float = 2e5, kt: float | None = None,
             friction: float = 0.0, gravity: float = 0.0, damping: float = 0.5,
             start_radius: float | None = None) -> Box:
    """Balls of ``radius`` (created at ``start_radius``) at ``x`` (n, 3) in a box of planar
    walls; gravity along −x. Time step (0.2 × critical) and damping are those of
    ``radius`` (orchestrator.contact)."""
    out.mkdir(parents=True, exist_ok=True)
    kt = kn if kt is None else kt
    mass = DENSITY * 4 / 3 * math.pi * radius ** 3
    contact = ContactModel(kn, kt, friction, friction, mass, damping)
    contact = replace(contact, timestep=0.2 * contact.critical_timestep)
    lmp = Liggghts(MPI.COMM_WORLD, log=out / "log.liggghts", screen=out / "screen.liggghts")
    dem = Dem(lmp, wall_model="model hooke/stiffness tangential history", wall_keywords="limitForce on",
              workdir=out)
    pad = 4 * radius
    size = np.asarray(size, float)
    dem.run_template("setup.in", processors="* * *", box=new_box(-pad, size[0] + pad, -pad, size[1] + pad,
                                                                  -pad, size[2] + pad), skin=0.4 * radius,
                     **contact_properties(kn, kt, contact.gamma, contact.gamma_wall, friction, friction),
                     timestep=contact.timestep, gravity=gravity, thermo=10 ** 6)
    dem.define_pair_computes()
    dem.set_walls(box_walls(size, out))
    dem.add_balls(x, 2 * (start_radius or radius), DENSITY)
    return Box(dem, contact)


def random_box(out: Path, n: int, size: float, radius: float, grow: float, seed: int = 1, **kw) -> Box:
    """``n`` balls placed at random (half size, no overlap), grown to ``grow``·radius in 30 stages."""
    rng = np.random.default_rng(seed)
    small = 0.5 * radius
    points: list[np.ndarray] = []
    while len(points) < n:
        p = rng.uniform(small, size - small, 3)
        if all(np.linalg.norm(p - q) > 2 * small for q in points):
            points.append(p)
    box = open_box(out, [size] * 3, np.array(points), grow * radius, start_radius=small, **kw)
    for k in range(1, 31):
        d = 2 * (small + (grow * radius - small) * k / 30)
        box.dem.set_size(d, DENSITY)
        box.dem.run(100)
    return box
