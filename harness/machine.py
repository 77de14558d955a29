"""What kind of machine this is: architecture, CPU vendor and widest vector unit.

A run repeats bit for bit on one kind of machine, not across kinds: the last-bit rounding of
contact solving and of torch's CPU kernels differs between CPUs and grows over a rollout or a
training run. Run folders record the kind (``provenance.json``) and the golden regression files
are stored per kind (``tests/golden/regenerate.py``), so that a difference can be traced to it.
"""

from __future__ import annotations

import platform
from pathlib import Path

import torch

VECTOR_UNITS = ("avx512f", "avx2", "avx", "sse4_2", "sve", "asimd")  # widest first, as /proc/cpuinfo names them


def cpuinfo() -> dict[str, str]:
    """The first processor's fields from /proc/cpuinfo (empty where there is none)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return {}
    fields: dict[str, str] = {}
    for line in text.split("\n\n")[0].splitlines():
        key, _, value = line.partition(":")
        fields.setdefault(key.strip(), value.strip())
    return fields


def machine_kind(info: dict[str, str] | None = None, architecture: str | None = None) -> str:
    """e.g. ``x86_64-AuthenticAMD-avx2``, from ``info`` (default: this machine's /proc/cpuinfo)."""
    info = cpuinfo() if info is None else info
    flags = set((info.get("flags") or info.get("Features") or "").split())
    implementer = info.get("CPU implementer")
    vendor = info.get("vendor_id") or (f"implementer{implementer}" if implementer else "unknown")
    vector = next((unit for unit in VECTOR_UNITS if unit in flags), "scalar")
    return f"{architecture or platform.machine()}-{vendor}-{vector}"


def machine_description() -> dict:
    """The kind, the CPU's model name and the level of torch's CPU kernels (e.g. ``AVX2``)."""
    return {"kind": machine_kind(), "cpu": cpuinfo().get("model name", "unknown"),
            "torch_cpu_kernels": torch.backends.cpu.get_cpu_capability()}
