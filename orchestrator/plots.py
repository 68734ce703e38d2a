"""Plots of run histories (PNG)."""
from __future__ import annotations

import textwrap
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from orchestrator.output import increment_times, read_history  # noqa: E402


def plot_compress(history: Path, png: Path, slide: bool = False):
    """Piston force against stroke, the wall pressure profile along the tube per increment;
    with ``slide``, the share of the piston force the wall carries while the bore slides
    (history group "slide") against Janssen's at full mobilisation."""
    h = read_history(history)
    fig, axes = plt.subplots(1, 3 if slide else 2, figsize=(16 if slide else 11, 4.2))
    a, b = axes[:2]
    stroke_mm = h["stroke"] * 1e3
    a.plot(stroke_mm, h["piston_force"], "o-", label="piston")
    a.plot(stroke_mm, h["bottom_force"], "s--", label="bottom cap")
    a.set(xlabel="piston stroke (mm)", ylabel="axial force (N)", title="Forces on the ends")
    a.legend()
    a.grid(alpha=0.3)
    for k, (x, p) in enumerate(zip(h["bin_centres"], h["wall_pressure"])):     # the column shortens
        b.plot(x * 1e3, p * 1e-3, label=f"{stroke_mm[k]:.3f} mm")
    b.set(xlabel="position along the tube from the bottom cap (mm)", ylabel="wall normal pressure (kPa)",
          title="Wall pressure profile per increment")
    b.legend(title="stroke", fontsize=8)
    b.grid(alpha=0.3)
    if slide:
        s, c = read_history(history, "slide"), axes[2]
        slid = np.r_[0.0, s["slid"]] * 1e3
        c.plot(slid, 100 * np.r_[-h["wall_axial_force"][-1] / h["piston_force"][-1], s["wall_share"]], "o-",
               label="wall's share of the piston force")
        c.plot(slid[1:], 100 * s["janssen_share"], "k--", label="Janssen, full mobilisation")
        c.set(xlabel="bore slid along the pressed filler (mm)", ylabel="share of the piston force (%)",
              title="The bore sliding past the column")
        c.legend(fontsize=8, loc="lower right")
        c.grid(alpha=0.3)
        m = c.twinx()
        m.plot(slid, 100 * np.r_[h["friction_mobilisation"][-1], s["friction_mobilisation"]], "s:", color="tab:orange")
        m.set_ylabel("wall friction mobilised (%, squares)", color="tab:orange")
        m.set_ylim(0, 105)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


def plot_bench(results: dict, out: Path):
    """The accelerator benchmark: convergence per size, time against N, time against accuracy."""
    packings = list(results["sizes"])
    colours = {"liggghts": "k", "eq3.2": "tab:blue", "eq3.2-exact": "tab:purple", "eq3.1": "tab:orange",
               "eq3.2-cg": "tab:green", "eq3.2-superlu": "tab:brown"}
    fig, axes = plt.subplots(1, len(packings), figsize=(4.6 * len(packings), 4.2), squeeze=False)
    for ax, n in zip(axes[0], packings):
        for method, trace in results["sizes"][n]["traces"].items():
            t = [max(p[0], 1e-3) for p in trace]
            ax.loglog(t, [p[1] for p in trace], "-", color=colours.get(method), label=method, lw=1.2)
        for tol in {r["tolerance"] for r in results["runs"]}:
            ax.axhline(tol, color="grey", lw=0.6, ls=":")
        ax.set(xlabel="wall time (s)", ylabel="unbalanced ratio (at rest)", title=n.replace(" ", ", N = "))
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "convergence.png", dpi=110)
    plt.close(fig)

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.2))
    tolerances = sorted({r["tolerance"] for r in results["runs"]})
    for family, style in (("frictionless", "-"), ("frictional", "--")):
        for method in colours:
            for tol, marker in zip(tolerances, "s^o"):
                # Log axes: a tolerance met at the start (time 0) and the reference's own
                # error (0) are left out, not drawn at an arbitrary floor.
                rows = [r for r in results["runs"] if r["method"] == method and r["tolerance"] == tol
                        and r["reached"] and r["family"] == family and r["time_s"] > 0]
                if rows:
                    a.loglog([r["n_particles"] for r in rows], [r["time_s"] for r in rows],
                             marker + style, color=colours[method], label=f"{family} {method} to {tol:g}")
                rows = [r for r in rows if (r["force_error"] or 0) > 0]
                if rows:
                    b.loglog([r["time_s"] for r in rows], [r["force_error"] for r in rows],
                             marker, color=colours[method], mfc="none" if family == "frictional" else None,
                             label=f"{family} {method} at {tol:g}")
    a.set(xlabel="particles N", ylabel="wall time to tolerance (s)",
          title="Scaling (a tolerance met at the start not drawn)")
    b.set(xlabel="wall time (s)", ylabel="contact force error vs reference",
          title="Speed against accuracy (the reference itself omitted)")
    for ax in (a, b):
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "scaling.png", dpi=110)
    plt.close(fig)


def plot_wall_pressure(x: np.ndarray, force: np.ndarray, area: np.ndarray, png: Path, title: str):
    """The DEM wall forces as the FEM received them: radial nodal force over each inner-wall
    node's share of the wall area (Pa), on the unrolled wall (axial position vs angle)."""
    radial = x[:, 1:] / np.linalg.norm(x[:, 1:], axis=1, keepdims=True)
    pressure = np.einsum("ij,ij->i", force[:, 1:], radial) / area
    angle = np.degrees(np.arctan2(x[:, 2], x[:, 1]))
    fig, ax = plt.subplots(figsize=(9, 4.2))
    sc = ax.scatter(x[:, 0] * 1e3, angle, c=pressure * 1e-3, s=6, cmap="viridis")
    fig.colorbar(sc, ax=ax, label="nodal wall pressure (kPa)")
    ax.set(xlabel="position along the tube (mm)", ylabel="angle around the tube (deg)", title=title)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


def plot_compare(runs: list[dict], png: Path):
    """Runs of one case side by side (see orchestrator.studies.compare); for the elbow also the
    final shape: ovality along the blank and its difference from the first run."""

    shapes = all("ovality" in r["history"] for r in runs)
    fig, axes = plt.subplots(2, 3 if shapes else 2, figsize=(16 if shapes else 11, 8))
    a, b, c, d = axes[0, 0], axes[0, 1], axes[1, 0], axes[1, 1]
    width = 0.8 / len(runs)
    for k, r in enumerate(runs):
        h = r["history"]
        stroke = h["stroke"] * 1e3
        a.plot(stroke, h["piston_force"], "o-", label=r["label"])
        steps = np.arange(1, len(stroke) + 1)
        b.bar(steps + (k - (len(runs) - 1) / 2) * width, increment_times(h), width, label=r["label"])
        c.plot(steps, h["elapsed_s"], "o-", label=r["label"])
        d.semilogy(steps, h["unbalanced_ratio"], "o-", label=r["label"])
    a.set(xlabel="stroke (mm)", ylabel="piston force (N)", title="Forming force")
    b.set(xlabel="increment", ylabel="wall time (s)", title="Wall time per increment")
    c.set(xlabel="increment", ylabel="wall time (s)", title="Cumulative wall time")
    d.set(xlabel="increment", ylabel="unbalanced ratio", title="Unbalanced ratio at the end of each increment")
    used = [a, b, c, d]
    if shapes:
        e, f = axes[0, 2], axes[1, 2]
        first = runs[0]["history"]
        for r in runs:
            h = r["history"]
            e.plot(h["position_mm"], h["ovality"][-1] * 100, ".-", label=r["label"])
            if len(h["ovality"]) == len(first["ovality"]):
                f.plot(h["position_mm"], (h["ovality"][-1] - first["ovality"][-1]) * 100, ".-", label=r["label"])
        e.set(xlabel="position along the blank (mm, reference)", ylabel="ovality (%)", title="Final ovality")
        f.set(xlabel="position along the blank (mm, reference)", ylabel="ovality − first run's (% points)",
              title="Final shape difference")
        used += [e, f]
    for ax in used:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


def plot_elbow(history: Path, plots: Path):
    """The elbow's outputs: forming force and bend against stroke (forming.png), and the
    last increment's shape along the blank: ovality, wall thickness, inner-arc line (shape.png)."""
    h = read_history(history)
    stroke = h["stroke"] * 1e3
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.2))
    a.plot(stroke, h["piston_force"], "o-", label="forming force (punch)")
    a.plot(stroke, h["tube_punch_force"], "s--", label="on the tube's end")
    a.plot(stroke, h["filler_punch_force"], "^--", label="on the filler")
    a.set(xlabel="stroke (mm)", ylabel="force along the punch axis (N)", title="Forming force")
    a.legend(fontsize=8)
    b.plot(stroke, h["bend_angle_deg"], "o-")
    b2 = b.twinx()
    b2.plot(stroke, h["wrinkle_mm"] * 1e3, "s--", color="tab:red")
    b.set(xlabel="stroke (mm)", ylabel="bend angle of the front end (deg)", title="Bend and wrinkling indicator")
    b2.set_ylabel("inner-arc waviness: largest 2nd difference (µm)", color="tab:red")
    for ax in (a, b):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(plots / "forming.png", dpi=110)
    plt.close(fig)

    x = h["position_mm"]
    fig, (a, b, c) = plt.subplots(1, 3, figsize=(15, 4.2))
    a.plot(x, h["ovality"][-1] * 100, "o-")
    a.set(xlabel="position along the blank from its rear end (mm, reference)",
          ylabel="ovality (D_max − D_min) / D0 (%)", title=f"Ovality at stroke {stroke[-1]:.1f} mm")
    b.plot(x, (h["thickness_min"][-1] - 1) * 100, "v-", label="thinnest on the ring")
    b.plot(x, (h["thickness_max"][-1] - 1) * 100, "^-", label="thickest on the ring")
    b.set(xlabel="position along the blank (mm, reference)", ylabel="wall thickness change (%)",
          title="Wall thickness")
    b.legend(fontsize=8)
    c.plot(x, h["inner_arc_distance_mm"][-1], ".-")
    c.set(xlabel="position along the blank (mm, reference)", ylabel="distance from the die centreline (mm)",
          title="Inner-arc line (wrinkles show as waves)")
    for ax in (a, b, c):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(plots / "shape.png", dpi=110)
    plt.close(fig)


def plot_tradeoff(rows: list[dict], png: Path):
    """Wall time against the error of each run of a sweep (orchestrator.tradeoff), one
    panel per error; the Pareto front joined, the reference (error 0) at the bottom."""
    keys = [k for k in ("force_error", "shape_error") if all(k in r for r in rows)]
    fig, axes = plt.subplots(1, len(keys), figsize=(6.5 * len(keys), 5), squeeze=False)
    names = {"force_error": "forming force at full stroke, relative error",
             "shape_error": f"final {rows[0]['shape_name']}, {'relative' if rows[0]['shape_relative'] else 'absolute'} error"}
    for ax, key in zip(axes[0], keys):
        t = np.array([r["wall_time_s"] for r in rows]) / 60
        e = np.array([r[key] for r in rows])
        ax.scatter(t, e, color="tab:blue", zorder=3)
        for r, ti, ei in zip(rows, t, e):
            ax.annotate(r["label"], (ti, ei), fontsize=7, xytext=(4, 3), textcoords="offset points")
        front = np.array([r[f"pareto_{key}"] for r in rows])
        order = np.argsort(t[front])
        ax.plot(t[front][order], e[front][order], "-", color="tab:red", label="Pareto front")
        ax.set(xlabel="wall time (min)", ylabel=names[key], title=f"Speed against accuracy: {key.replace('_', ' ')}")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


EXTREME_COLUMNS = [("cutbacks", "cutbacks", "{:d}"), ("max_overlap_ratio", "overlap / R", "{:.3f}"),
                   ("max_die_penetration_t", "die pen. / t", "{:.3f}"),
                   ("worst_unbalanced_ratio", "worst ratio", "{:.2e}"),
                   ("newton_per_increment", "Newton / incr.", "{:.1f}"),
                   ("energy_residual", "energy resid.", "{:.2%}"), ("wrinkle_t", "wrinkle / t", "{:.3f}")]
GRADE_COLOURS = {"green": "#b7e1a1", "amber": "#ffd27f", "red": "#f4a3a3", "none": "#eeeeee"}


def plot_extremes(rows: list[dict], thresholds: dict, png: Path):
    """One page: a row per case, its outcome and each measure coloured green / amber / red
    by ``thresholds`` (green up to the first value, amber up to the second)."""
    header = ["case", "outcome"] + [name for _, name, _ in EXTREME_COLUMNS]
    cells, colours = [], []
    for r in rows:
        outcome = "completed" if r["completed"] else "stopped: " + str(r["cause"]).split(" (")[0].split("; ")[0]
        outcome = textwrap.fill(textwrap.shorten(outcome, 130, placeholder=" …"), 65)
        line, shade = [r["label"], outcome], ["#ffffff", GRADE_COLOURS["green" if r["completed"] else "red"]]
        for key, _, fmt in EXTREME_COLUMNS:
            value = r.get(key)
            line.append("–" if value is None else fmt.format(value))
            shade.append(GRADE_COLOURS[r["grades"][key]])
        cells.append(line)
        colours.append(shade)
    fig, ax = plt.subplots(figsize=(17, 1.2 + 0.4 * len(rows)))
    ax.axis("off")
    table = ax.table(cellText=cells, cellColours=colours, colLabels=header, cellLoc="center", bbox=[0, 0, 1, 1],
                     colWidths=[0.12, 0.34] + [0.077] * len(EXTREME_COLUMNS))
    table.auto_set_font_size(False)
    table.set_fontsize(8)
    legend = "; ".join(f"{name}: green ≤ {thresholds[key][0]:g}, amber ≤ {thresholds[key][1]:g}"
                       for key, name, _ in EXTREME_COLUMNS)
    ax.set_title("The coupled elbow at the edges of the process window (red above amber)\n" + legend, fontsize=8)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


def plot_stiffness(rows: list[dict], png: Path):
    """The filler-stiffness study (orchestrator.studies.filler): the forming force and the
    largest ovality at full stroke against kn (completed runs, the staggered and strong
    schemes apart), and each run's forming force against stroke (where it stopped marked)."""
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.8))
    for scheme, marker in (("strong", "o"), ("staggered", "s")):
        done = sorted((r for r in rows if r["completed"] and r["settings"].get("coupling.scheme") == scheme),
                      key=lambda r: r["kn"])
        if done:
            kn = [r["kn"] for r in done]
            axes[0].plot(kn, [r["forming_force_N"] for r in done], marker + "-", label=scheme)
            axes[1].plot(kn, [100 * r["final_max_ovality"] for r in done], marker + "-", label=scheme)
    for r in rows:
        if "force_N" not in r:
            continue
        line, = axes[2].plot(r["stroke_mm"], r["force_N"], "-", label=r["label"])
        if not r["completed"]:
            axes[2].plot(r["stroke_mm"][-1], r["force_N"][-1], "x", color=line.get_color(), markersize=9)
    for r in rows:
        if r["label"] == "material" and r["completed"]:
            for ax in axes[:2]:
                ax.axvline(r["kn"], color="0.6", ls=":", label=f"material (Hertz) {r['kn']:.3g} N/m")
    axes[0].set(xscale="log", xlabel="kn = kt (N/m)", ylabel="forming force at full stroke (N)")
    axes[1].set(xscale="log", xlabel="kn = kt (N/m)", ylabel="largest ovality at full stroke (%)")
    axes[2].set(xlabel="stroke (mm)", ylabel="forming force (N)", title="x: the run stopped")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("The elbow against the filler's contact stiffness (cases/elbow-small.toml)")
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)
