"""Plots of run histories (PNG)."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from orchestrator.output import read_history  # noqa: E402


def plot_compress(history: Path, png: Path):
    """Piston force against stroke, and the wall pressure profile along the tube per increment."""
    h = read_history(history)
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.2))
    stroke_mm = h["stroke"] * 1e3
    a.plot(stroke_mm, h["piston_force"], "o-", label="piston")
    a.plot(stroke_mm, h["bottom_force"], "s--", label="bottom cap")
    a.set(xlabel="piston stroke (mm)", ylabel="axial force (N)", title="Forces on the ends")
    a.legend()
    a.grid(alpha=0.3)
    x_mm = h["bin_centres"] * 1e3
    for k, p in enumerate(h["wall_pressure"]):
        b.plot(x_mm, p * 1e-3, label=f"{stroke_mm[k]:.3f} mm")
    b.set(xlabel="position along the tube from the bottom cap (mm)", ylabel="wall normal pressure (kPa)",
          title="Wall pressure profile per increment")
    b.legend(title="stroke", fontsize=8)
    b.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)
