"""Draw the MVRL diagram of the guide: the three views, the future head, the TD3 heads and the clustering loop.

Run by ``docs/conf.py`` at every build; ``python docs/_scripts/mvrl_diagram.py OUT.png`` draws it by hand.
"""

import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import FancyBboxPatch  # noqa: E402

COLORS = {"input": "#e8eef7", "view": "#d5e8d4", "future": "#fff2cc", "head": "#f8cecc", "buffer": "#e1d5e7"}


def box(ax: plt.Axes, x: float, y: float, w: float, h: float, text: str, kind: str) -> tuple[float, float, float, float]:
    """
    Draw a rounded box with centred text.

    :param ax: the axes
    :param x: left edge
    :param y: bottom edge
    :param w: width
    :param h: height
    :param text: the label
    :param kind: a key of ``COLORS``
    :return: the box as ``(x, y, w, h)``
    """
    ax.add_patch(
        FancyBboxPatch((x, y), w, h, boxstyle="round,pad=0.02,rounding_size=0.08", fc=COLORS[kind], ec="#444", lw=1.2)
    )
    ax.text(x + w / 2, y + h / 2, text, ha="center", va="center", fontsize=9.5)
    return x, y, w, h


def arrow(ax: plt.Axes, start: tuple[float, float], end: tuple[float, float], style: str = "-", text: str = "") -> None:
    """
    Draw an arrow, with an optional label at its middle.

    :param ax: the axes
    :param start: tail point
    :param end: head point
    :param style: line style (``"--"`` for the gradient-free clustering path)
    :param text: label
    """
    ax.annotate("", xy=end, xytext=start, arrowprops={"arrowstyle": "-|>", "color": "#333", "lw": 1.1, "linestyle": style})
    if text:
        ax.text((start[0] + end[0]) / 2 + 0.08, (start[1] + end[1]) / 2, text, fontsize=8, color="#333", va="center")


def right(b: tuple[float, float, float, float]) -> tuple[float, float]:
    """:param b: a box
    :return: the middle of its right edge"""
    return b[0] + b[2], b[1] + b[3] / 2


def left(b: tuple[float, float, float, float]) -> tuple[float, float]:
    """:param b: a box
    :return: the middle of its left edge"""
    return b[0], b[1] + b[3] / 2


def top(b: tuple[float, float, float, float]) -> tuple[float, float]:
    """:param b: a box
    :return: the middle of its top edge"""
    return b[0] + b[2] / 2, b[1] + b[3]


def bottom(b: tuple[float, float, float, float]) -> tuple[float, float]:
    """:param b: a box
    :return: the middle of its bottom edge"""
    return b[0] + b[2] / 2, b[1]


def draw(path: str) -> None:
    """
    Draw the diagram and save it.

    :param path: the image file to write
    """
    fig, ax = plt.subplots(figsize=(13, 7))
    ax.set_xlim(0, 13)
    ax.set_ylim(-0.6, 6.4)
    ax.axis("off")

    window = box(ax, 0.1, 4.5, 3.0, 0.9, "window of the last n steps\n(obs, action, mask), oldest first", "input")
    obs = box(ax, 0.1, 2.9, 3.0, 0.8, "current observation $o_t$", "input")
    gru = box(ax, 3.6, 4.5, 2.6, 0.9, "history view\nGRU, 5 steps per GRU step,\nLayerNorm", "view")
    mlp = box(ax, 3.6, 2.9, 2.6, 0.8, "present view\nMLP", "view")
    future = box(ax, 6.6, 3.65, 2.4, 0.9, "future view\nembedding of\n(history, present)", "future")
    pred = box(ax, 6.6, 2.0, 2.4, 0.9, "linear head: predicted\n$o_{t+1}$ and $r_t$\n(auxiliary MSE loss)", "future")
    fused = box(ax, 9.5, 3.65, 1.4, 0.9, "features\n(concatenated)", "view")
    actor = box(ax, 11.3, 4.5, 1.6, 0.8, "actor\n(TD3)", "head")
    critic = box(ax, 11.3, 2.9, 1.6, 0.8, "twin critics\n(TD3)", "head")
    buffer = box(ax, 0.1, 0.3, 3.0, 0.9, "replay buffer\nwindows rebuilt at sample time", "buffer")
    kmeans = box(ax, 6.6, 0.3, 2.4, 0.9, "multi-view k-means\nevery cluster_freq steps", "buffer")

    arrow(ax, right(window), left(gru))
    arrow(ax, right(obs), left(mlp))
    arrow(ax, right(gru), (6.6, 4.3))
    arrow(ax, right(mlp), (6.6, 3.85))
    arrow(ax, bottom(future), top(pred))
    arrow(ax, (9.0, 4.1), left(fused))
    arrow(ax, right(pred), (9.9, 3.65))
    arrow(ax, (6.2, 4.85), (9.7, 4.55))
    arrow(ax, (6.2, 3.2), (9.5, 3.75))
    arrow(ax, right(fused), left(actor))
    arrow(ax, right(fused), left(critic))
    arrow(ax, top(buffer), bottom(obs), text="batches")
    arrow(ax, right(buffer), left(kmeans), "--")
    ax.text(3.3, 0.95, "each stored transition, no gradient:\nhistory, present + action, future", fontsize=8)
    ax.annotate(
        "",
        xy=(2.0, 0.3),
        xytext=(7.8, 0.3),
        arrowprops={"arrowstyle": "-|>", "color": "#333", "lw": 1.1, "connectionstyle": "arc3,rad=-0.25"},
    )
    labels = "labels; from then on a share\ncluster_sample_ratio of each batch\nis drawn evenly across the clusters"
    ax.text(9.2, 0.35, labels, fontsize=8)
    title = "MVRL: three views of each step, TD3 on the fused features, optional clustering of the replay buffer"
    ax.text(0.2, 6.0, title, fontsize=12)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


if __name__ == "__main__":
    draw(sys.argv[1] if len(sys.argv) > 1 else "mvrl_diagram.png")
