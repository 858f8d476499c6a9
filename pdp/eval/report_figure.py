"""The report's foot-contact figure (the paper's Figure 5): left-foot first landings after a
15 % push, one colour per push direction, over the ground-truth distribution."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

COLOURS = {0.0: "tab:blue", 90.0: "tab:orange", 180.0: "tab:green", 270.0: "tab:red"}
WORDS = {0.0: "push forward", 90.0: "push to the left", 180.0: "push backward", 270.0: "push to the right"}


def foot_contacts_figure(truth: Mapping[tuple[float, float], np.ndarray],
                         panels: Sequence[tuple[str, Mapping[str, list]]], path: Path) -> str:
    """Draw one panel per policy (its label and its id evaluation's ``left_touchdowns``,
    "direction/fraction" -> landings) over ``truth`` ((direction, fraction) -> the push
    expert's landings) into the PNG ``path``; the markdown that shows it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(panels), figsize=(5 * len(panels), 5), squeeze=False)
    for ax, (label, landings) in zip(axes[0], panels):
        for (d, f), pts in truth.items():
            if abs(f - 0.15) > 1e-9 or not len(pts):
                continue
            # Plotted as the paper does: +x right, +y forward.
            ax.scatter(-pts[:, 1], pts[:, 0], s=90, color=COLOURS[d], alpha=0.15, edgecolors="none")
            got = np.array(landings.get(f"{d:g}/{f:g}", []))
            if len(got):
                ax.scatter(-got[:, 1], got[:, 0], s=22, color=COLOURS[d], label=WORDS[d])
        for d, colour in COLOURS.items():
            a = np.radians(d)  # from the facing: 0 forward (+y here), 90 left (-x here)
            ax.annotate("", xytext=(0.0, 0.0), xy=(-0.3 * np.sin(a), 0.3 * np.cos(a)),
                        arrowprops={"arrowstyle": "->", "color": colour, "lw": 2})
        ax.set_xlim(-1.0, 1.0)
        ax.set_ylim(-0.8, 1.6)
        ax.set_title(f"{label}: left-foot landings after a 15 % push")
        ax.set_xlabel("right (m)")
        ax.set_ylabel("forward (m)")
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:  # a policy without landings has no legend
            ax.legend(loc="lower right", fontsize=8)
    fig.text(0.5, 0.005, "shaded: the push expert's landings under the collection noise (our ground truth); "
                         "dots: the policy; arrows: push directions; origin: the pelvis at the push",
             ha="center", fontsize=8)
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return f"![Left-foot landings after a 15 % push]({path.name})"
