"""The scorecard figure: rules by cases, coloured by the cell score, the settled share written in each cell."""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["scorecard_figure"]


def scorecard_figure(scores, settled, order, title: str, out: Path) -> list[str]:
    """Draw `scores` (mechanism x case cell scores) with the settled shares of `settled`
    (same shape) in the cells, rules in `order` (rank order), into scorecard.png/.svg."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scores = scores.reindex(index=order)
    settled = settled.reindex(index=scores.index, columns=scores.columns)
    rows, cols = scores.shape
    fig, ax = plt.subplots(figsize=(max(6.0, 3.0 + 0.7 * cols), 1.8 + 0.42 * rows), constrained_layout=True)
    image = ax.imshow(scores.to_numpy(float), cmap="viridis", vmin=0.0, vmax=1.0, aspect="auto")
    for i in range(rows):
        for j in range(cols):
            share = settled.iat[i, j]
            text = "--" if not np.isfinite(share) else f"{100 * share:.0f}%"
            colour = "black" if scores.iat[i, j] > 0.6 else "white"
            ax.text(j, i, text, ha="center", va="center", fontsize=7, color=colour)
    ax.set_xticks(range(cols), scores.columns, rotation=60, ha="right", fontsize=8)
    ax.set_yticks(range(rows), scores.index, fontsize=8)
    ax.set_title(title, fontsize=9)
    bar = fig.colorbar(image, ax=ax, shrink=0.8)
    bar.set_label("cell score", fontsize=8)
    names = []
    for suffix in ("png", "svg"):
        fig.savefig(out / f"scorecard.{suffix}", dpi=130)
        names.append(f"scorecard.{suffix}")
    plt.close(fig)
    return names
