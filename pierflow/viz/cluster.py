"""The figure of the page "Beyond one machine" (book/cluster.md), drawn from ``study ray-speedup``'s JSON.

Left: the measured wall times of the same work with ``--workers`` and with ``--ray``, every repeat
a dot and the median a bar.  Right: the projected collection times on N nodes beside the full
profile's training time, which no number of nodes shortens (one process per model).

``python -m pierflow.viz.cluster data/results/ray_speedup.json book/_static/cluster_speedup.png``
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

from ..config import DATA_DIR

FULL_RUN = DATA_DIR / "results" / "reproduce_full.json"


def training_s(path=FULL_RUN) -> float | None:
    """The full profile's training steps, summed (seconds), from its recorded run."""
    try:
        steps = json.loads(Path(path).read_text())["steps"]
    except (OSError, ValueError, KeyError):
        return None
    return sum(s["wall_s"] for s in steps if str(s.get("step", "")).startswith("train-"))


def figure(doc: dict, train_s: float | None = None):
    """The two panels (a matplotlib figure)."""
    import matplotlib.pyplot as plt
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(10, 3.8))
    runs, med = doc["runs"], doc["median_s"]
    for i, what in enumerate(("collect", "bench")):
        for j, (how, colour) in enumerate((("pool", "tab:blue"), ("ray", "tab:orange"))):
            x = i * 3 + j
            ax.bar(x, med[what][how], color=colour, alpha=0.6, label=f"--{'workers' if how == 'pool' else how}"
                   if i == 0 else None)
            ax.plot([x] * len(runs[what][how]), runs[what][how], "k.", ms=6)
    ax.set_xticks([0.5, 3.5], [f"collect {doc['rollouts']} rollouts", f"bench {doc['episodes']} MPC episodes"])
    ax.set_ylabel("wall time (s)")
    ax.set_title(f"measured: {doc['workers']} CPUs, {doc['repeats']} repeats (dots), medians (bars)")
    ax.legend(frameon=False)
    proj = doc["projection"]
    nodes = proj["nodes"]
    for row in proj["collect_s"]:
        bx.plot(nodes, [row[str(n)] for n in nodes], "o-", label=f"collect {row['rollouts']} rollouts")
    if train_s:
        bx.axhline(train_s, color="k", ls="--", label=f"full profile's training ({train_s / 3600:.1f} h, serial)")
    bx.set_xscale("log", base=2)
    bx.set_yscale("log")
    bx.set_xticks(nodes, [str(n) for n in nodes])
    bx.set_xlabel(f"nodes of {proj['cpus_per_node']} CPUs")
    bx.set_ylabel("projected wall time (s)")
    bx.set_title("projected from the measured time per rollout")
    bx.legend(frameon=False, fontsize=8)
    fig.tight_layout()
    return fig


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if len(argv) != 2:
        print("usage: python -m pierflow.viz.cluster STUDY.json OUT.png", file=sys.stderr)
        return 2
    fig = figure(json.loads(Path(argv[0]).read_text()), training_s())
    fig.savefig(argv[1], dpi=110)
    print(f"wrote {argv[1]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
