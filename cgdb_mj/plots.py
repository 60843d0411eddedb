"""Figures, apart from computing: imported only by command-line tools and notebooks."""

from __future__ import annotations

from pathlib import Path


def plot_precision_recall(descriptors: list[dict], path: str | Path, title: str = "") -> None:
    """Precision/recall curves like the paper's Fig. 2: one per descriptor (dicts with
    ``descriptor``, ``recall``, ``precision``, averaged over queries), written to ``path`` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4.5), dpi=120)
    for d in descriptors:
        style = "--" if d.get("omega") is None else "-"
        ax.plot(d["recall"], d["precision"], style, marker=".", label=d["descriptor"].replace("_", " "))
    ax.set_xlabel("recall")
    ax.set_ylabel("precision (interpolated, averaged over queries)")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
