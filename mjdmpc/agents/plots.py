"""The plot of a run's message ages: what each agent used, how old, and what was lost."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mjdmpc import palette


def message_ages(arrays: dict[str, np.ndarray], path: Path, title: str = "") -> Path:
    """Writes the oldest message each agent used per step (top) and the messages lost and
    late per step, over all links (bottom).

    Args:
        arrays: ``AgentTeamController.arrays()``: ``t`` (K,), ``max_age_s``, ``lost``,
            ``late`` (K, n).
        path: the .png to write.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = arrays["t"]
    ages = arrays.get("max_age_s", np.zeros((len(t), 0)))
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    for i in range(ages.shape[1] if ages.ndim == 2 else 0):
        top.step(t, ages[:, i], where="post", color=palette.color(i), label=f"UAV {i + 1}")
    top.set_ylabel("oldest message used [s]")
    if ages.ndim == 2 and ages.shape[1] <= 10:
        top.legend(loc="upper right", fontsize=7, ncol=5)
    for name, style in (("lost", "-"), ("late", "--")):
        if name in arrays and len(arrays[name]):
            bottom.step(t, arrays[name].sum(axis=1), where="post", linestyle=style, label=name)
    bottom.set_ylabel("messages per step")
    bottom.set_xlabel("t [s]")
    bottom.legend(loc="upper right", fontsize=7)
    fig.suptitle(title or "agent messages")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
