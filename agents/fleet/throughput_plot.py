"""The fleet-throughput figure of docs/performance.md: missions per minute against couriers, per layout, beside the
no-contention bound (`minifab bench fleet --plot OUT.png [--plot-with RUN.json ...]`, matplotlib Agg)."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path

__all__ = ["throughput_figure", "throughput_points"]


def throughput_points(result: Mapping) -> list[tuple[int, float, float]]:
    """(couriers, missions per minute, no-contention bound) of one `bench fleet` result, by fleet size: the mean
    over seeds where the result has one (``means``), else the seated rows' own (the mean if a size has several)."""
    by_size: dict[int, list[tuple[float, float]]] = {}
    for mean in result.get("means", ()):
        by_size[mean["couriers"]] = [(mean["throughput_per_min"], mean["no_contention_per_min"])]
    for row in result.get("virtual_time", ()):
        if row.get("seated") and row["couriers"] not in {m["couriers"] for m in result.get("means", ())}:
            by_size.setdefault(row["couriers"], []).append((row["throughput_per_min"], row["no_contention_per_min"]))
    points = []
    for size in sorted(by_size):
        pairs = by_size[size]
        points.append((size, sum(p[0] for p in pairs) / len(pairs), sum(p[1] for p in pairs) / len(pairs)))
    return points


def throughput_figure(results: Iterable[Mapping], out: Path, title: str = "") -> Path:
    """Draw every result's `throughput_points` (solid: the fleet; dashed, same colour: the bound) into ``out``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 4.8))
    for index, result in enumerate(results):
        points = throughput_points(result)
        if not points:
            continue
        colour = f"C{index}"
        name = Path(str(result.get("layout", f"layout {index + 1}"))).stem
        sizes = [p[0] for p in points]
        ax.plot(sizes, [p[1] for p in points], "o-", color=colour, label=f"{name}: fleet")
        ax.plot(sizes, [p[2] for p in points], "s--", color=colour, alpha=0.6, label=f"{name}: no-contention bound")
    ax.set_xlabel("couriers")
    ax.set_ylabel("missions per minute (virtual time)")
    ax.set_title(title or "minifab bench fleet: throughput against fleet size")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
