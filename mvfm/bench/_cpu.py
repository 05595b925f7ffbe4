"""How much of the CPU the benchmark actually had: Linux's /proc/stat counters around a run.

On a shared virtual machine the hypervisor may run other guests on our cores; that time is counted as *steal*.
Timings taken while steal is high are inflated, by far more than the stolen fraction when it lands inside timed
calls (docs/decisions.md), so every benchmark JSON records it and the CLI prints it beside the results. 0% steal
is necessary, not sufficient, for a clean timing: neighbours also share caches and memory bandwidth, which
/proc/stat cannot show.

Every JSON also names the CPU (:func:`cpu_identity`: model, torch's CPU capability, native bf16), since the
same command measures very differently on another processor (bf16 weights are faster than fp32 with AMX and
slower without native bf16).
"""

from __future__ import annotations

import os
from pathlib import Path

FIELDS = ("user", "nice", "system", "idle", "iowait", "irq", "softirq", "steal")


def read_cpu_times(path: str | Path = "/proc/stat") -> dict[str, int] | None:
    """The aggregate ``cpu`` line of /proc/stat as {field: jiffies}, or None where it does not exist."""
    try:
        with open(path) as f:
            first = f.readline().split()
    except OSError:
        return None
    if not first or first[0] != "cpu":
        return None
    values = [int(v) for v in first[1 : 1 + len(FIELDS)]]
    return dict(zip(FIELDS, values + [0] * (len(FIELDS) - len(values))))


def cpu_share(before: dict[str, int] | None, after: dict[str, int] | None) -> dict[str, float] | None:
    """Fractions of the elapsed CPU time (all cores) that were busy, idle and stolen between two readings."""
    if before is None or after is None:
        return None
    delta = {k: after[k] - before[k] for k in FIELDS}
    total = sum(delta.values())
    if total <= 0:
        return None
    busy = delta["user"] + delta["nice"] + delta["system"] + delta["irq"] + delta["softirq"]
    return {
        "busy_fraction": busy / total,
        "idle_fraction": (delta["idle"] + delta["iowait"]) / total,
        "steal_fraction": delta["steal"] / total,
    }


def cpu_identity() -> dict[str, object]:
    """The processor a benchmark ran on: ``cpu_model`` (/proc/cpuinfo), ``cpu_capability`` (torch's ATen kernel
    level, e.g. AVX2 or AVX512), ``native_bf16`` (AMX-BF16 / AVX512-BF16) and ``cpu_count``."""
    from mvfm.perception.inference import cpu_capability, cpu_model_name, native_bf16

    return {"cpu_model": cpu_model_name(), "cpu_capability": cpu_capability(), "native_bf16": native_bf16(),
            "cpu_count": os.cpu_count()}


def describe_cpu(identity: dict[str, object]) -> str:
    """One line for the console."""
    return (f"CPU: {identity['cpu_model']}, {identity['cpu_count']} cores, torch CPU capability "
            f"{identity['cpu_capability']}, native bf16: {'yes' if identity['native_bf16'] else 'no'}")


def describe(share: dict[str, float] | None) -> str:
    """One line for the console."""
    if share is None:
        return "CPU share: unknown (no /proc/stat)"
    line = (f"CPU share during the run: busy {share['busy_fraction']:.0%}, idle {share['idle_fraction']:.0%}, "
            f"stolen by the hypervisor {share['steal_fraction']:.0%}")
    if share["steal_fraction"] > 0.05:
        line += " -- timings are inflated; rerun when steal is near 0"
    return line
