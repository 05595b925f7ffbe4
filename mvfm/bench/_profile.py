"""The summary of a ``torch.profiler`` run that ``bench pretrain --profile`` and ``bench rl --profile`` print."""

from __future__ import annotations

from typing import Any


def profile_summary(profiler, parts: list[str], count: int, median_ms: float, unit: str,
                    top: int = 12) -> dict[str, Any]:
    """Each labelled part's ms per ``unit`` (a step, an update) and the ``top`` other operators by their own ms per
    ``unit``, each with its share of the ``median_ms`` a ``unit`` took, over ``count`` profiled units."""
    events = profiler.key_averages()
    totals = {e.key: e.cpu_time_total / 1000 / count for e in events}
    rows = [{"part": n, f"ms_per_{unit}": totals.get(n, 0.0), f"share_of_{unit}": totals.get(n, 0.0) / median_ms}
            for n in parts]
    ops = sorted((e for e in events if e.key not in parts and not e.key.startswith("ProfilerStep")),
                 key=lambda e: -e.self_cpu_time_total)[:top]
    return {f"median_ms_per_{unit}": median_ms, "parts": rows,
            "top_operators": [{"operator": e.key, f"self_ms_per_{unit}": e.self_cpu_time_total / 1000 / count,
                               f"calls_per_{unit}": e.count / count,
                               f"share_of_{unit}": e.self_cpu_time_total / 1000 / count / median_ms} for e in ops]}
