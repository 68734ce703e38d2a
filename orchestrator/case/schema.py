"""The case format: one pydantic section per TOML section, values in SI (m, kg, s, N,
Pa, rad), each field's range and unit, the checks across sections and the values derived
from them. Quantities are read by :mod:`orchestrator.case.quantities`, files by
:mod:`orchestrator.case.files`."""
from __future__ import annotations

import json
import math
import os
from typing import Literal, Optional, Union

from pydantic import BaseModel, Field, root_validator, validator

from orchestrator.case.quantities import STEP_EXAMPLES, InSteps, quantity, strict
from orchestrator.contact import ContactModel

# Memory per ball of a run: LIGGGHTS with its contact lists gathered took 1.8 kB per ball
# (settles of 5k and 40k balls: 184 and 247 MB at most), doubled for the outputs and
# temporaries; the accelerator's factor adds about 12 bytes per nonzero of L, ~1,000 per
# ball (9.6M at 10k balls).
BALL_BYTES = 4000
ACCELERATOR_BALL_BYTES = 12000


# Largest in-plane aspect ratio (along / around, either way) of the blank's FEM elements.
ELEMENT_ASPECT = 10.0
# In-plane FEM element size (along and around) against the ball diameter, a rule of thumb:
# above 4 a wall facet holds several balls in its flat (the STL is the FEM's facets) and
# the nodal loads average many contacts; below 1/8 a contact is a point load on a patch of
# elements far finer than the ball. The shipped cases lie within 0.2 to 1.9.
ELEMENT_PER_BALL = (0.125, 4.0)
# The tube past its limit point (wrinkling, ovalisation, the collapse behind the plug): on the
# limit-point benchmark (D 30 mm, t 0.3 mm; docs/validation.md) the peak and the load 10 mm of travel
# past it are within 1 % and 3 % of the finest CalculiX run (two elements through the wall), and the curve
# within 2.2 % of CalculiX's on the same mesh, with elements along of 0.3125 mm, two through the wall and
# selective integration (0.625 mm: +6.5 % at 10 mm; one through: a plastic hinge carries 0.861 of its
# moment; 3 mm with full integration: twice the load). A case's elements along where the tube bends
# are held to the same fraction of its own thin wall's axisymmetric wrinkle half-wavelength
# 1.728 √(r t) (r the mid-surface radius; 3.65 mm there).
SOFTENING_ELEMENT = (0.3125e-3, 30e-3, 0.3e-3)     # m: the element along, the D and t it was validated on
SOFTENING_THROUGH = 2                              # elements through the wall (fem.through: why two)
# Elements along behind the fine zone (fem.fine_along) grow by this factor each, up to fem.along's length.
FINE_GROWTH = 1.2
# compress: the longest slide of the bore along the pressed filler, in ball diameters. The
# bore's mesh then starts that far below the bottom cap, within LIGGGHTS' box (2 diameters).
SLIDE_PER_DIAMETER = 1.5


def half_wavelength(outer_diameter: float, thickness: float) -> float:
    """The thin wall's axisymmetric wrinkle half-wavelength 1.728 √(r t) (m), r the mid-surface radius."""
    return 1.728 * math.sqrt((outer_diameter - thickness) / 2 * thickness)


def softening_resolution(case: "Case") -> dict:
    """The elbow's FEM elements along where it bends against the length the tube past its
    limit point needs (the benchmark's SOFTENING_ELEMENT, scaled by the wrinkle
    half-wavelength), mm, and a warning naming the fields (fem.along or fem.fine_along,
    fem.fine_length, fem.element) where they fall short: the results past the limit
    point are then too stiff."""
    tube, fem = case.tube, case.fem
    size, diameter, thickness = SOFTENING_ELEMENT
    half_wave = half_wavelength(tube.outer_diameter, tube.wall_thickness)
    limit = size * half_wave / half_wavelength(diameter, thickness)
    along = fem.fine_along or tube.straight_length / default_along(tube, fem)
    fine_length = fine_zone(case) if fem.fine_along else tube.straight_length
    short = []
    if along > limit * (1 + 1e-9):
        short.append(f"fem.fine_along = {fem.fine_along * 1e3:.3g} mm" if fem.fine_along else
                     f"fem.along = {default_along(tube, fem)} ({along * 1e3:.3g} mm along)")
    if fine_length < case.load.stroke * (1 - 1e-9):
        short.append(f"fem.fine_length = {fine_length * 1e3:.3g} mm, less than the stroke {case.load.stroke * 1e3:.3g} mm")
    if fem.element != "selective":
        short.append(f"fem.element = \"{fem.element}\"")
    if fem.through < SOFTENING_THROUGH:
        short.append(f"fem.through = {fem.through}")
    warning = None
    if short:
        warning = (", ".join(short) + ": past the tube's limit point (wrinkling, ovalisation, the collapse behind "
                   "the plug) the FEM is too stiff: on the limit-point benchmark it comes within 3 % of the finest "
                   f"reference run 10 mm past the peak only with elements of at most {limit * 1e3:.3g} mm along here "
                   f"({limit / half_wave:.3g} of the wrinkle half-wavelength 1.728 √(r t) = {half_wave * 1e3:.3g} mm), "
                   f"{SOFTENING_THROUGH} through the wall and selective integration, i.e. fem.fine_along ≤ "
                   f"{limit * 1e3:.3g} mm over at least the stroke (fem.fine_length), "
                   f"fem.through ≥ {SOFTENING_THROUGH} and fem.element = \"selective\"; 3 mm elements with full "
                   "integration carry twice its load there (docs/validation.md)")
    return {"element_along_mm": along * 1e3, "limit_mm": limit * 1e3, "half_wavelength_mm": half_wave * 1e3,
            "fine_length_mm": fine_length * 1e3, "element": fem.element, "through": fem.through, "warning": warning}


def fine_zone(case: "Case") -> float:
    """The front length of the blank meshed at fem.fine_along (m): fem.fine_length,
    default the stroke (the material that passes the bend)."""
    return min(case.fem.fine_length or case.load.stroke, case.tube.straight_length)


def default_along(tube: "Tube", fem: "Fem") -> int:
    """FEM elements along the blank: fem.along, default about as long as wide."""
    return fem.along or max(1, round(tube.straight_length / (math.pi * tube.outer_diameter / fem.around)))


def max_balls(accelerated: bool = False) -> int:
    """The most balls a run can hold in half this machine's memory (BALL_BYTES per ball,
    and ACCELERATOR_BALL_BYTES more with the accelerator)."""
    per_ball = BALL_BYTES + (ACCELERATOR_BALL_BYTES if accelerated else 0)
    return int(0.5 * os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / per_ball)


def Q(unit: str, default=..., **limits):
    """A dimensional field in SI ``unit``; ``limits`` are pydantic's gt/ge/lt/le in SI."""
    return Field(default, unit=unit, **limits)


def QS(unit: str, default, low: float, high: float, steps: float, **info):
    """A DEM time ("s") or rate ("1/s") that may be counted in time steps instead
    (:class:`~orchestrator.case.quantities.InSteps`, made SI by :class:`Case`): in SI
    within [``low``, ``high``] (a time above 0), in steps at most ``steps``."""
    return Field(default, unit=unit, steps=(low, high, steps), **info)


def in_si(section: "Section", step: float, *names: str) -> "Section":
    """``section`` with its fields ``names`` that count DEM steps made SI at the time step
    ``step`` (s)."""
    values = {n: getattr(section, n).si(step) for n in names if isinstance(getattr(section, n), InSteps)}
    return section.copy(update=values) if values else section


class Section(BaseModel):
    class Config:
        extra = "forbid"
        validate_assignment = True
        arbitrary_types_allowed = True

    @validator("*", pre=True)
    def _units(cls, value, field):
        extra = field.field_info.extra
        if value is None:
            return value
        if "steps" not in extra:
            return quantity(value, extra["unit"]) if "unit" in extra else strict(value, field)
        unit, (low, high, most) = extra["unit"], extra["steps"]
        value = quantity(value, unit, steps=True)
        if isinstance(value, InSteps):
            if value.value > most:
                raise ValueError(f"allowed at most {most:g} {'steps' if value.power > 0 else 'per step'}")
        elif not (low <= value <= high and (value > 0 or unit != "s")):
            raise ValueError(f"{value:g} {unit}: allowed {low:g} {'<' if unit == 's' else '<='} value <= {high:g} "
                             f"{unit}, or counted in DEM steps (e.g. \"{STEP_EXAMPLES[unit]}\")")
        return value


class Tube(Section):
    """Tube blank. For DEM-only scenes the bore (D − 2t) is a rigid wall."""
    outer_diameter: float = Q("m", gt=0, le=1.0)
    wall_thickness: float = Q("m", gt=0)
    bend_radius: float = Q("m", 0.0, ge=0)
    bend_angle: float = Q("rad", 0.0, ge=0, le=math.pi)
    straight_length: float = Q("m", gt=0, le=10.0)
    wall_segments: int = Field(48, ge=8, le=1024)
    bore: Literal["faceted", "smooth"] = Field("faceted", description="settle, compress: the rigid bore as a mesh of "
                                                                       "wall_segments facets, or a smooth frictionless "
                                                                       "cylinder (LIGGGHTS' primitive wall)")

    @property
    def bore_radius(self) -> float:
        return self.outer_diameter / 2 - self.wall_thickness

    @root_validator(skip_on_failure=True)
    def _geometry(cls, v):
        if v["wall_thickness"] >= v["outer_diameter"] / 2:
            raise ValueError(f"wall_thickness = {v['wall_thickness'] * 1e3:g} mm: must be less than "
                             f"half the outer_diameter ({v['outer_diameter'] * 500:g} mm)")
        if v["bend_angle"] > 0 and v["bend_radius"] <= v["outer_diameter"] / 2:
            raise ValueError(f"bend_radius = {v['bend_radius'] * 1e3:g} mm: must exceed half the "
                             f"outer_diameter ({v['outer_diameter'] * 500:g} mm) when bend_angle > 0")
        return v


class Particles(Section):
    """Monodisperse steel or cast-iron balls, linear (hooke/stiffness) contacts."""
    diameter: float = Q("m", gt=0)
    density: float = Q("kg/m^3", gt=0, le=30000)
    kn: Optional[float] = Q("N/m", None, gt=0, le=1e12)
    kt: Optional[float] = Q("N/m", None, gt=0, le=1e12)
    youngs_modulus: Optional[float] = Q("Pa", None, gt=0, le=1e13)
    poisson_ratio: Optional[float] = Field(None, ge=0, lt=0.5)
    characteristic_velocity: float = Q("m/s", 1.0, gt=0)
    operating_pressure: Optional[float] = Q("Pa", None, gt=0, le=1e9)   # with youngs_modulus: Hertz at its contact force
    friction: float = Field(0.05, ge=0, le=10)
    wall_friction: float = Field(0.05, ge=0, le=10)
    fill_fraction: Optional[float] = Field(None, gt=0, le=0.64)
    count: Optional[int] = Field(None, ge=1, le=5_000_000)

    @root_validator(skip_on_failure=True)
    def _choices(cls, v):
        if (v["fill_fraction"] is None) == (v["count"] is None):
            raise ValueError("give exactly one of fill_fraction (0 < f <= 0.64) or count")
        if v["kn"] is None and v["youngs_modulus"] is None:
            raise ValueError("give the stiffness: kn (and optionally kt), or youngs_modulus and poisson_ratio")
        if v["kn"] is not None and v["youngs_modulus"] is not None:
            raise ValueError("give kn/kt or youngs_modulus/poisson_ratio, not both")
        if v["youngs_modulus"] is not None and v["poisson_ratio"] is None:
            raise ValueError("poisson_ratio is required with youngs_modulus (0 <= nu < 0.5)")
        if v["operating_pressure"] is not None and v["youngs_modulus"] is None:
            raise ValueError("operating_pressure: the stiffness at a bed pressure needs youngs_modulus and "
                             "poisson_ratio, not kn")
        return v

    @property
    def mass(self) -> float:
        return self.density * math.pi * self.diameter ** 3 / 6


class Dem(Section):
    timestep: Optional[float] = Q("s", None, gt=0)
    timestep_fraction: float = Field(0.2, gt=0, le=1.0)
    damping: float = Field(0.3, ge=0, le=1.0, description="normal contact damping, fraction of critical")
    viscous_damping: Union[float, InSteps] = QS("1/s", 0.0, 0, 1e6, 1, description="global damping rate c "
                                                "(1/s, or per DEM step): F = -m c v")
    gravity: float = Q("m/s^2", 9.81, ge=0, le=1e4)
    settle_tolerance: float = Field(1e-2, gt=0, lt=1)
    max_settle_time: Union[float, InSteps] = QS("s", 0.1, 0, 100, 1e9)
    check_every: int = Field(2000, ge=10, le=10_000_000)
    seed: int = Field(15485863, ge=10001, le=2**31 - 1)
    max_overlap: float = Field(0.4, gt=0, le=1.0, description="largest pair or wall overlap, fraction of the "
                                                              "ball radius; above it an increment is cut back")
    mirrored_fill: bool = Field(False, description="full model: the packing's z < 0 half mirrors its z > 0 half "
                                                   "(to compare with the half model)")
    require_relaxed: bool = Field(False, description="stop the run when a relaxation ends above its tolerance "
                                                     "(dem.settle_tolerance, or accelerator.tolerance)")


class Load(Section):
    stroke: float = Q("m", 0.0, ge=0)
    increments: int = Field(1, ge=1, le=100000)
    piston_speed: float = Q("m/s", 0.05, gt=0, le=100)
    relax_time: Union[float, InSteps] = QS("s", 0.01, 0, 100, 1e9)
    follow_fraction: float = Field(0.1, gt=0, le=1.0, description="elbow: largest ball move per wall update, "
                                                                   "fraction of the ball diameter")
    follow_steps: int = Field(50, ge=1, le=1_000_000, description="elbow: LIGGGHTS steps after each wall update")
    filler_pressure: float = Q("Pa", 0.0, ge=0, le=1e9)   # elbow: the punch face pre-compresses the filler to this
    slide: float = Q("m", 0.0, ge=0)   # compress: after the stroke the bore slides this far along the pressed filler
    max_cutbacks: int = Field(4, ge=0, le=20, description="coupled scenes: halvings of a diverging increment "
                                                          "in a row before the run stops")


class AcceleratorSettings(Section):
    """The equilibrium accelerator (orchestrator.accelerator): a network push per load
    change, then damped dynamics ("push"), or the paper's trigger ("paper")."""
    mode: Literal["off", "eq3.2", "eq3.1"] = "off"
    trigger: Literal["push", "paper"] = "push"
    tolerance: float = Field(1e-4, gt=0, lt=1)
    check_every: int = Field(100, ge=1, le=10_000_000, description="push: LIGGGHTS steps between ratio checks")
    window: int = Field(200, ge=4, le=10_000_000, description="paper: steps with an unchanged contact set")
    trigger_fraction: float = Field(0.0, ge=0, le=0.1)
    max_pushes: int = Field(8, ge=1, le=1000)
    max_newton: int = Field(60, ge=1, le=1000, description="paper: Newton steps of one network solve")
    push_newton: int = Field(1, ge=1, le=1000, description="push: Newton steps of the push's network solve")
    linear_solver: Literal["mumps", "cholmod", "cg"] = "mumps"
    write_history: bool = True
    geometric: bool = True


class Output(Section):
    profile_bins: int = Field(20, ge=1, le=10000)
    snapshot_every: Optional[int] = Field(None, ge=1, le=100000)   # elbow: VTK of the balls every k increments (and the last)


class Fem(Section):
    """The tube in dolfinx (coupled scenes): mesh and stainless steel. The material
    defaults are assumed (the paper gives none): typical of 1Cr18Ni9Ti, a 321-type
    austenitic stainless, E 190–206 GPa, ν 0.3, σ0.2 200–260 MPa. No yield_stress: elastic."""
    around: int = Field(64, ge=8, le=1024)
    along: Optional[int] = Field(None, ge=1, le=100000)    # default: elements about as long as wide
    # elements through the wall: past the limit point a plastic hinge's moment σy t²/4 is carried exactly by
    # two (|z| linear in each), by one at 0.861 of it (3 Gauss points through)
    through: int = Field(1, ge=1, le=4)
    young_modulus: float = Q("Pa", 200e9, gt=0, le=1e12)
    poisson_ratio: float = Field(0.3, gt=-1.0, lt=0.5)
    yield_stress: Optional[float] = Q("Pa", None, gt=0)
    swift_strength: float = Q("Pa", 0.0, ge=0)
    swift_exponent: float = Field(0.0, ge=0, lt=1)
    filler_stiffness: float = Q("N/m^3", 0.0, ge=0, le=1e16)   # elbow: see fem.tube.Tube._foundation
    element: Literal["full", "selective"] = "full"   # the P2 hex's integration (fem.solid.ELEMENTS)
    # elbow: elements this long along the front fine_length of the blank (default the stroke), graded
    # ×FINE_GROWTH towards the rear up to fem.along's length; none: equal elements
    fine_along: Optional[float] = Q("m", None, gt=0)
    fine_length: Optional[float] = Q("m", None, gt=0)

    @validator("around")
    def _quarters(cls, v):
        if v % 4:
            raise ValueError(f"around = {v}: must be a multiple of 4 (the blank is built in quarters)")
        return v


class Coupling(Section):
    """elbow: the FEM–DEM increment. "staggered": the paper's section 4, the FEM once with
    the last DEM state's forces and the constant predictor fem.filler_stiffness. "strong":
    the FEM with the filler's wall stiffness from its contact network (``tangent``),
    anchored at the wall the filler was relaxed against, and the filler column's against
    the front plug (its secant over the iterations), FEM and DEM iterated within the
    increment until the interface converges."""
    scheme: Literal["staggered", "strong"] = "staggered"
    tangent: Literal["local", "network"] = Field(
        "local", description="strong: the filler's stiffness in the FEM's Newton: each wall contact's spring in "
                               "series with its ball's other contacts, compression only (local), or the contact "
                               "network condensed on the wall's contacts, linear (network)")
    max_iterations: int = Field(12, ge=1, le=100, description="strong: FEM solves per increment at most")
    acceleration: Literal["none", "aitken", "iqn-ils"] = Field(
        "aitken", description="strong: the wall the filler next relaxes against: the last FEM solve's (none), "
                            "Aitken's relaxation of it, or IQN-ILS over the increment's iterations "
                            "(orchestrator.quasi_newton)")
    displacement_tolerance: float = Field(1e-3, gt=0, le=1, description="strong: largest change of the wall's "
                                                                         "motion between iterations, fraction of the "
                                                                         "wall thickness")
    force_tolerance: float = Field(0.01, gt=0, le=1, description="strong: the DEM's wall forces against those the "
                                                                 "FEM carried, norm of the difference over the "
                                                                 "norm of the DEM's")
    relax_fraction: float = Field(1.0, ge=0, le=1, description="strong: the least relaxation of each interface "
                                                                "iteration after the increment's first, fraction of "
                                                                "load.relax_time (its forces are checked against "
                                                                "those the FEM carried either way)")
    friction_loads: Literal["each", "first"] = Field(
        "each", description="strong: the tangential (friction) part of the filler's wall loads: each interface "
                            "iteration's relaxed filler's (each), or the increment's first relaxation's, held "
                            "through its iterations (first: LIGGGHTS drops the wall contacts' history with every "
                            "wall update, so an iteration's friction is what its relaxation rebuilt)")
    springs: Literal["fixed", "measured"] = Field(
        "fixed", description="strong, tangent = \"local\": the local springs as derived (fixed), or scaled by the "
                             "filler's measured answer to each interface re-solve against their prediction, the "
                             "scale kept across increments (measured, ElbowScene.scale_springs)")


class Die(Section):
    """The rigid die of the elbow scene: its bore follows the tube's centreline (entry
    straight of the blank's length, the bend, an exit straight)."""
    clearance: float = Q("m", 1e-5, ge=0, le=0.01)
    friction: float = Field(0.05, ge=0, le=1)
    penalty: float = Q("N/m^3", 1e13, gt=0, le=1e18)
    exit_length: float = Q("m", 0.05, ge=0, le=10.0)
    leading_plug: float = Q("m", 0.0, ge=0, le=1.0)   # rigid plug in the front end, riding the die centreline (0: none)


class Limits(Section):
    """elbow: where a run stops, its cause named (the README's operating window)."""
    die_penetration: float = Field(0.1, gt=0, le=10, description="largest die penetration, fraction of the wall "
                                                                 "thickness")
    wrinkle: float = Field(0.25, gt=0, le=100, description="wrinkling onset: the wrinkle indicator (inner arc), "
                                                           "fraction of the wall thickness")
    energy_residual: float = Field(0.05, gt=0, le=1, description="largest |energy-balance residual|, fraction of the "
                                                                 "punch work (orchestrator.energy)")
    warn_only: list[Literal["die_penetration", "wrinkle", "energy_residual"]] = Field(
        [], description="limits that give a warning on each increment past them (and the first passage in "
                        "summary limits_passed) instead of stopping the run")


class Case(BaseModel):
    class Config:
        extra = "forbid"

    @validator("scene", "symmetry", pre=True)
    def _choice(cls, value, field):
        return strict(value, field)

    scene: Literal["settle", "compress", "bulge", "elbow"]
    symmetry: Literal["full", "half"] = "full"   # "half": the z >= 0 half, cut on the bend plane (symmetry walls)
    tube: Tube
    particles: Particles
    dem: Dem = Dem()
    load: Load = Load()
    accelerator: AcceleratorSettings = AcceleratorSettings()
    output: Output = Output()
    fem: Fem = Fem()
    die: Die = Die()
    coupling: Coupling = Coupling()
    limits: Limits = Limits()

    @root_validator(skip_on_failure=True)
    def _consistency(cls, v):
        tube, p, dem, load = v["tube"], v["particles"], v["dem"], v["load"]
        bore = 2 * tube.bore_radius
        if p.diameter >= bore / 2:
            raise ValueError(f"particles.diameter = {p.diameter * 1e3:g} mm: must be less than half the "
                             f"tube bore ({bore * 1e3:g} mm) for a packing")
        contact = ContactModel.from_sections(p, dem)
        v["dem"] = dem = in_si(dem, contact.timestep, "max_settle_time").copy(
            update={"viscous_damping": contact.viscous})      # the contact model made it SI
        v["load"] = load = in_si(load, contact.timestep, "relax_time")
        dt_c = contact.critical_timestep
        if dem.timestep is not None and dem.timestep > dt_c:
            raise ValueError(f"dem.timestep = {dem.timestep:g} s: above the critical step "
                             f"{dt_c:.3g} s = sqrt(m / max(kn, 2.5 kt)); "
                             f"allowed 0 < timestep <= {dt_c:.3g} s")
        if v["scene"] in ("compress", "bulge", "elbow") and load.stroke <= 0:
            raise ValueError(f"load.stroke = 0: the {v['scene']} scene needs a stroke > 0")
        if v["scene"] == "elbow":
            if load.stroke >= tube.straight_length:
                raise ValueError(f"load.stroke = {load.stroke * 1e3:g} mm: must be less than the straight_length "
                                 f"({tube.straight_length * 1e3:g} mm): the punch stays in the die's entry")
            die_length = tube.bend_radius * tube.bend_angle + v["die"].exit_length
            if load.stroke > die_length:
                raise ValueError(f"load.stroke = {load.stroke * 1e3:g} mm: must be at most the die beyond the bend's "
                                 f"start, tube.bend_radius × bend_angle + die.exit_length = {die_length * 1e3:.4g} mm "
                                 "(the blank's front end would leave the die)")
        elif load.stroke >= 0.5 * tube.straight_length:
            raise ValueError(f"load.stroke = {load.stroke * 1e3:g} mm: must be less than half the "
                             f"straight_length ({tube.straight_length * 500:g} mm)")
        if v["accelerator"].mode == "eq3.1" and not contact.frictional:
            raise ValueError("accelerator.mode = \"eq3.1\": tangential springs and rotations need friction > 0; "
                             "a frictionless case uses \"eq3.2\"")
        if v["scene"] == "elbow" and (tube.bend_angle <= 0 or tube.bend_radius <= 0):
            raise ValueError("tube.bend_angle and tube.bend_radius: the elbow scene needs a bend "
                             "(bend_angle in (0, 180 deg], bend_radius > outer_diameter / 2)")
        if v["coupling"].scheme == "strong" and v["scene"] != "elbow":
            raise ValueError(f"coupling.scheme = \"strong\": for the elbow scene, not {v['scene']}; "
                             "use \"staggered\"")
        if v["coupling"].springs == "measured" and v["coupling"].tangent != "local":
            raise ValueError("coupling.springs = \"measured\": scales the local springs (coupling.tangent = "
                             f"\"local\"), not {v['coupling'].tangent}")
        if v["symmetry"] == "half":
            if v["scene"] not in ("bulge", "elbow"):
                raise ValueError(f"symmetry = \"half\": for the coupled scenes (bulge, elbow), not {v['scene']}; "
                                 "use symmetry = \"full\"")
        width = math.pi * tube.outer_diameter / v["fem"].around
        if v["scene"] in ("bulge", "elbow") and v["fem"].along is not None:
            length = tube.straight_length / v["fem"].along
            if not 1 / ELEMENT_ASPECT <= length / width <= ELEMENT_ASPECT:
                lo, hi = (max(1, math.ceil(tube.straight_length / (width * ELEMENT_ASPECT))),
                          math.floor(tube.straight_length * ELEMENT_ASPECT / width))
                raise ValueError(f"fem.along = {v['fem'].along}: elements {length * 1e3:.3g} mm along against "
                                 f"{width * 1e3:.3g} mm around (fem.around = {v['fem'].around}), an aspect ratio of "
                                 f"{length / width:.3g}; allowed 1/{ELEMENT_ASPECT:g} to {ELEMENT_ASPECT:g}, i.e. "
                                 f"along = {lo} to {hi}")
        fine = v["fem"].fine_along
        if (fine is not None or v["fem"].fine_length is not None) and v["scene"] != "elbow":
            raise ValueError(f"fem.fine_along, fem.fine_length: for the elbow scene, not {v['scene']}")
        if v["fem"].fine_length is not None and fine is None:
            raise ValueError("fem.fine_length: needs fem.fine_along (the element length over it)")
        if fine is not None:
            coarse = tube.straight_length / default_along(tube, v["fem"])
            if fine > coarse or not width / ELEMENT_ASPECT <= fine:
                raise ValueError(f"fem.fine_along = {fine * 1e3:.3g} mm: allowed {width / ELEMENT_ASPECT * 1e3:.3g} mm "
                                 f"(1/{ELEMENT_ASPECT:g} of the {width * 1e3:.3g} mm around) to {coarse * 1e3:.3g} mm "
                                 f"(fem.along's elements, the coarsest)")
        if v["scene"] in ("bulge", "elbow"):
            along = default_along(tube, v["fem"])
            sizes = {"fem.around": (v["fem"].around, width), "fem.along": (along, tube.straight_length / along)}
            if fine is not None:
                sizes["fem.fine_along"] = (f"{fine * 1e3:.4g} mm", fine)
            lo, hi = ELEMENT_PER_BALL
            for name, (value, size) in sizes.items():
                if not lo * p.diameter <= size <= hi * p.diameter:
                    raise ValueError(f"{name} = {value}: FEM elements {size * 1e3:.3g} mm "
                                     f"{name[4:]} against particles.diameter = {p.diameter * 1e3:g} mm, "
                                     f"{size / p.diameter:.3g} ball diameters; allowed {lo:g} to {hi:g}")
        accelerated = v["accelerator"].mode != "off"
        balls, most = _particle_count(v), max_balls(accelerated)
        if balls > most:
            field = "particles.count" if p.count is not None else "particles.diameter"
            raise ValueError(f"{field}: {balls:.3g} balls (particles.diameter = {p.diameter * 1e3:g} mm) do not fit "
                             f"this machine's memory; allowed up to {most:.3g} balls"
                             + (" with the accelerator" if accelerated else ""))
        if tube.bore == "smooth" and (v["scene"] not in ("settle", "compress") or p.wall_friction > 0):
            raise ValueError(f"tube.bore = \"smooth\": for the rigid tube of settle and compress, frictionless "
                             f"(particles.wall_friction = 0), not the {v['scene']} scene with wall_friction = "
                             f"{p.wall_friction:g}")
        if load.slide > 0:
            most = SLIDE_PER_DIAMETER * p.diameter
            if v["scene"] != "compress" or tube.bore != "faceted":
                raise ValueError(f"load.slide = {load.slide * 1e3:g} mm: for the compress scene's faceted bore, "
                                 f"not the {v['scene']} scene with tube.bore = \"{tube.bore}\"; use slide = 0")
            if load.slide > most:
                raise ValueError(f"load.slide = {load.slide * 1e3:g} mm: allowed 0 to {most * 1e3:.3g} mm "
                                 f"({SLIDE_PER_DIAMETER:g} × particles.diameter: the bore's mesh, that much longer, "
                                 "stays in LIGGGHTS' box)")
        if v["scene"] != "elbow" and tube.bend_angle > 0:
            raise ValueError(f"tube.bend_angle > 0: the {v['scene']} scene needs a straight tube (bend_angle = 0)")
        return v

    @property
    def contact_model(self) -> ContactModel:
        """kn, kt, damping, friction and the time step (orchestrator.contact)."""
        return ContactModel.from_sections(self.particles, self.dem)

    @property
    def timestep(self) -> float:
        """The DEM time step (s): dem.timestep, or dem.timestep_fraction × the critical step."""
        return self.contact_model.timestep

    @property
    def half(self) -> bool:
        """A half model, cut on the bend plane z = 0."""
        return self.symmetry == "half"

    @property
    def mirrored(self) -> bool:
        """A full model filled with a packing mirrored about z = 0 (dem.mirrored_fill)."""
        return self.dem.mirrored_fill and not self.half

    @property
    def mirror(self) -> int:
        """Copies of the modelled part that make the whole: 2 for a half model, else 1."""
        return 2 if self.half else 1

    @property
    def particle_count(self) -> int:
        """Balls in the modelled part: a half model holds half the filler, a mirrored
        fill twice a half model's."""
        return _particle_count(self.dict() | {"tube": self.tube, "particles": self.particles, "dem": self.dem})

    @property
    def fem_along(self) -> int:
        """FEM elements along the blank: fem.along, default about as long as wide; with
        fem.fine_along, those of :attr:`fem_stations`."""
        return default_along(self.tube, self.fem) if self.fem.fine_along is None else len(self.fem_stations) - 1

    @property
    def fem_stations(self):
        """The FEM elements' boundaries along the blank from its rear end (m, an array),
        or None for equal elements: fem.fine_along over the front :func:`fine_zone`,
        graded ×FINE_GROWTH towards the rear up to fem.along's length."""
        from meshes.blank import stations

        if self.fem.fine_along is None:
            return None
        length = self.tube.straight_length
        return stations(length, self.fem.fine_along, fine_zone(self), growth=FINE_GROWTH,
                        coarsest=length / default_along(self.tube, self.fem), at="end")

    def output_bytes(self) -> int:
        """An upper estimate of the run's outputs on disk (bytes), from sizes measured on
        the elbow runs, doubled: per ball 0.6 kB per particle snapshot and 0.5 kB in each
        of the two checkpoints that exist while one is renamed; per FEM vertex 50 B per
        increment (tube.h5, copied into the checkpoints); 0.5 MB of history and LIGGGHTS
        log per increment; increments counted twice for cutbacks."""
        balls, increments = self.particle_count, 2 * self.load.increments
        vertices = 0
        if self.scene in ("bulge", "elbow"):
            vertices = 2 * (self.fem.around // self.mirror + 1) * (self.fem_along + 1)
        snapshots = 2 + (increments // self.output.snapshot_every if self.output.snapshot_every else 0)
        estimate = (snapshots * 600 * balls + 2 * 500 * balls + 3 * increments * 50 * vertices
                    + increments * 500_000 + 10_000_000)
        return 2 * estimate


def _particle_count(v: dict) -> int:
    """Case.particle_count from the case's values ``v`` (validated sections)."""
    p, tube = v["particles"], v["tube"]
    if p.count is not None:
        return p.count
    mirrored = v["dem"].mirrored_fill and v["symmetry"] != "half"
    halves = 2 if mirrored else 2 if v["symmetry"] == "half" else 1
    volume = math.pi * tube.bore_radius ** 2 * tube.straight_length / halves
    n = max(1, round(p.fill_fraction * volume / (math.pi * p.diameter ** 3 / 6)))
    return 2 * n if mirrored else n


def default_settings() -> dict:
    """The defaults of the case's sections that have them (section → key → value, SI, as
    in a case's JSON): what a setting absent from an older case record stands for."""
    return {name: json.loads(field.default.json()) for name, field in Case.__fields__.items()
            if isinstance(field.default, BaseModel)}
