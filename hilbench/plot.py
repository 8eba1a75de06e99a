"""The paper's Fig. 9, from the bench: every step response on one plot."""

from __future__ import annotations

import io
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .metrics import Criteria
from .outputs import write_atomic

__all__ = ["plot_step_responses", "step_responses_png"]

Curves = Sequence[tuple[str, np.ndarray, np.ndarray, np.ndarray | None]]


def plot_step_responses(curves: Curves, path: str | Path, **options: Any) -> Path:
    """``step_responses_png`` written to ``path`` (whole or not at all)."""
    return write_atomic(path, step_responses_png(curves, **options))


def step_responses_png(
    curves: Curves,
    *,
    title: str,
    setpoint_m: float = 1.0,
    legend_title: str = "coloured: bench, black dashed: continuous reference",
    t_max_s: float | None = None,
    criteria: Criteria | None = None,
    settling_band: float = 0.02,
) -> bytes:
    """The plot as PNG bytes. ``curves``: (label, t after the step in s, bench level in m,
    reference level or None); the reference is drawn black and dashed, on top of the bench's
    line.
    With ``criteria``: the settling band around the setpoint (shaded) and the overshoot
    limit (a red line), for a step from 0 to ``setpoint_m`` (``settling_band``: as
    ``step_metrics``'s, a fraction of the step)."""
    import matplotlib

    matplotlib.use("Agg")  # files only: no display is needed or wanted
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 5.5), dpi=110)
    n = len(curves)
    for i, (label, t, y, ref) in enumerate(curves):
        # Each line thinner than the one before it: two responses that coincide (10 ms and
        # 10 ms with a 12-bit level) show as a line inside a wider one, not one hidden.
        width = 4.2 - 2.6 * i / (n - 1) if n > 1 else 2.2
        ax.plot(t, y, lw=width, alpha=0.85, label=label)
        if ref is not None:
            # Black, thin and on top: visible where the bench's line lies under it.
            ax.plot(t, ref, lw=0.9, ls=(0, (4, 3)), color="k", zorder=3)
    ax.axhline(setpoint_m, color="k", lw=0.6, ls=":")
    if criteria is not None:
        band = settling_band * setpoint_m
        ax.axhspan(
            setpoint_m - band,
            setpoint_m + band,
            color="tab:green",
            alpha=0.3,
            label=f"settling band ±{settling_band * 100:g} %",
        )
        ax.axhline(
            setpoint_m * (1 + criteria.overshoot_pct / 100),
            color="tab:red",
            lw=0.9,
            ls="-.",
            label=f"overshoot limit {criteria.overshoot_pct:g} %",
        )
    ax.set_xlabel("time after the step (s)")
    ax.set_ylabel("water level h (m)")
    ax.set_title(title, fontsize=10)
    if t_max_s is not None:
        ax.set_xlim(0, t_max_s)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="lower right", fontsize=9, title=legend_title, title_fontsize=8)
    fig.tight_layout()
    try:
        buf = io.BytesIO()
        fig.savefig(buf, format="png")
        return buf.getvalue()
    finally:
        plt.close(fig)
