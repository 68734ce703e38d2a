"""``make push-bend`` (``python3 -m orchestrator push-bend``): the tube alone (no filler) pushed into the elbow die's bend, with and
without the leading plug: does the front section turn with the die?

For each stroke it prints the front ring's rotation (the normal of its best-fit plane,
from the entry axis) beside the die's angle at the front ring's centre, how far that
centre is off the die's centreline, the largest lag of any ring's rotation behind the
die's angle at its centre, the punch force and the die's and the plug's reactions.
Units mm, N, degrees. Writes runs/push-bend/results.json.
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from fem.die import Die
from fem.material import choose_model
from fem.sections import ring_layout, section_frames
from fem.tube import Tube, TubeSetup
from meshes.blank import Blank
from meshes.tube import Centreline
from orchestrator.output import write_json
from orchestrator.studies.fem_benchmarks import STAINLESS


def push(plug: float, stroke: float, step: float, length: float = 40.0, along: int = 14, bend_radius: float = 45.0,
         say=print) -> list[dict]:
    """Push a D 30 × t 0.3 blank of ``length``, its front at the bend, into a 90° die
    (clearance 0.01 mm, penalty 1e4 N/mm³, friction 0.05) in steps of ``step`` up to
    ``stroke``; a leading plug of ``plug`` mm (0: none). One row per step."""
    line = Centreline(length, bend_radius, math.pi / 2, 30.0)
    tube = Tube(TubeSetup(Blank(15.0, 0.3, length, around=32, along=along), STAINLESS,
                          choose_model(STAINLESS, large_rotations=True),
                          die=Die(line, radius=15.01, friction=0.05, penalty=1e4), front_plug=plug))
    reference = tube.wall.points()
    rings = ring_layout(reference)
    angle = np.arctan2(reference[rings[0]][:, 2], reference[rings[0]][:, 1])
    rows = []
    for target in np.arange(1, round(stroke / step) + 1) * step:
        inc = tube.advance(float(target))
        centre, frame = section_frames(tube.wall.points(tube.solid.u)[rings], angle)
        turned = np.degrees(np.arctan2(frame[:, 1, 0], frame[:, 0, 0]))
        die_angle = np.degrees(np.maximum(0.0, np.arctan2(centre[:, 0] - length, bend_radius - centre[:, 1])))
        c = centre[-1]
        row = {"stroke_mm": float(target), "converged": inc.converged, "newton_iterations": inc.newton_iterations,
               "front_rotation_deg": float(turned[-1]), "die_angle_deg": float(die_angle[-1]),
               "worst_lag_deg": float(np.max(die_angle - turned)),
               "off_centreline_mm": float(np.linalg.norm(c - line.axis_point(c[None])[0])),
               "punch_force_N": tube.forming_force(), "die_force_N": tube.die_reaction().tolist(),
               "plug_force_N": tube.plug_reaction().tolist()}
        rows.append(row)
        say(f"plug {plug:g} mm, stroke {target:5.2f}: front turned {row['front_rotation_deg']:6.2f} deg "
            f"(die {row['die_angle_deg']:5.2f}), {row['off_centreline_mm']:.3f} mm off the centreline, sections "
            f"behind it lag the die by up to {row['worst_lag_deg']:.2f} deg; punch "
            f"{row['punch_force_N']:7.1f} N, die ({', '.join(f'{f:.1f}' for f in row['die_force_N'])}) N, "
            f"plug ({', '.join(f'{f:.1f}' for f in row['plug_force_N'])}) N; "
            f"{inc.newton_iterations} Newton iterations", flush=True)
        if not inc.converged:
            break
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python3 -m orchestrator push-bend", description=__doc__.splitlines()[0])
    ap.add_argument("--plugs", type=float, nargs="+", default=[0.0, 3.0], help="leading plug lengths (mm)")
    ap.add_argument("--stroke", type=float, default=2.0, help="mm")
    ap.add_argument("--step", type=float, default=0.5, help="mm")
    ap.add_argument("--out", type=Path, default=Path("runs/push-bend"))
    a = ap.parse_args(argv)
    results = {f"{plug:g}": push(plug, a.stroke, a.step) for plug in a.plugs}
    a.out.mkdir(parents=True, exist_ok=True)
    write_json(a.out / "results.json", {"plug_mm": results})
    print(f"wrote {a.out / 'results.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
