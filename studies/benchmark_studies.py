"""Study scaling figures (called by ``python -m studies.benchmark``): the insertion map's pairs per
second serially and on a local Dask cluster of 1 and 2 worker processes (start-up excluded)."""

from __future__ import annotations


def bench(figures: dict, say=print, quick: bool = False) -> None:
    from .insertion_map import run as run_map

    points = 200 if quick else 700
    rows = []
    for label, cfg in (("serial", {"scheduler": "none"}), ("1 worker", {"scheduler": "local", "workers": 1}),
                       ("2 workers", {"scheduler": "local", "workers": 2})):
        res = run_map(dict(cfg, points_per_region=points, block=50))
        key = "insertion_map_pairs_per_s_" + label.replace(" ", "_")
        figures[key] = res["pairs_per_s"]
        rows.append(f"{label} {res['pairs_per_s']:,.0f}")
    say(f"insertion map, {res['pairs']:,} pairs (native mode), pairs/s: " + ", ".join(rows)
        + f"; 2 workers / serial = {figures['insertion_map_pairs_per_s_2_workers'] / figures['insertion_map_pairs_per_s_serial']:.2f}")
