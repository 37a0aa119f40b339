"""Markdown tables that more than one report prints."""
from __future__ import annotations

import numpy as np

from scancell.service.planning import decision


def front_spread(candidates) -> list[str]:
    """How much each objective varies across the front's candidates, as Markdown table lines."""
    L = ["| objective | least | largest | (largest - least) / least |", "|---|---:|---:|---:|"]
    for row in decision.spread(np.array([c.objectives for c in candidates])):
        L.append(f"| {row['objective']} | {row['min']:.2f} {row['unit']} | {row['max']:.2f} {row['unit']} | "
                 f"{row['spread']:.1%} |")
    return L
