"""The paper's Fig. 9, from the bench: every step response on one plot."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .outputs import write_atomic

__all__ = ["plot_step_responses"]


def plot_step_responses(
    curves: Sequence[tuple[str, np.ndarray, np.ndarray, np.ndarray | None]],
    path: str | Path,
    *,
    title: str,
    setpoint_m: float = 1.0,
    legend_title: str = "solid: bench, dashed: continuous reference",
    t_max_s: float | None = None,
) -> Path:
    """``curves``: (label, t after the step in s, bench level in m, reference level or None)."""
    import matplotlib

    matplotlib.use("Agg")  # files only: no display is needed or wanted
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 5.5), dpi=110)
    for label, t, y, ref in curves:
        (line,) = ax.plot(t, y, lw=1.6, label=label)
        if ref is not None:
            ax.plot(t, ref, lw=0.9, ls="--", color=line.get_color(), alpha=0.8)
    ax.axhline(setpoint_m, color="k", lw=0.6, ls=":")
    ax.set_xlabel("time after the step (s)")
    ax.set_ylabel("water level h (m)")
    ax.set_title(title, fontsize=10)
    if t_max_s is not None:
        ax.set_xlim(0, t_max_s)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="lower right", fontsize=9, title=legend_title, title_fontsize=8)
    fig.tight_layout()
    try:
        return write_atomic(path, lambda f: fig.savefig(f, format="png"))
    finally:
        plt.close(fig)
