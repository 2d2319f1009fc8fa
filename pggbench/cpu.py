"""Which precisions this CPU computes natively: bf16 products need AVX512_BF16 or AMX_BF16.

Without either, torch emulates bf16 with fp32 instructions and conversions, and a bf16 cell is
far slower than an fp32 one: the hand task's learner update (3x256, batch 256, one thread) took
15.6x as long in bf16 as in fp32 on an AVX2-only AMD EPYC (2026-12, the machine shared), and
about 10x in the measurements the README's Performance section quotes. `run --precision bf16`
warns there; `pggbench bench` records the native precisions with its figures.
"""

from __future__ import annotations

BF16_FLAGS = ("avx512_bf16", "amx_bf16")  # /proc/cpuinfo's names of the bf16 instructions
EMULATED_BF16_SLOWDOWN = "10-16x"  # measured, see above


def cpu_flags() -> set[str] | None:
    """The first processor's flags in /proc/cpuinfo; None where there are none (not Linux, or
    not x86)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as lines:
            for line in lines:
                key, _, value = line.partition(":")
                if key.strip() == "flags":
                    return set(value.split())
    except OSError:
        pass
    return None


def native_precisions() -> list[str] | None:
    """The learner precisions this CPU runs natively: fp32, and bf16 with AVX512_BF16 or
    AMX_BF16; None where the CPU's flags are not known."""
    flags = cpu_flags()
    if flags is None:
        return None
    return ["fp32"] + (["bf16"] if flags & set(BF16_FLAGS) else [])


def bf16_warning(precisions: set[str], device: str) -> str | None:
    """The one-line warning for a CPU plan in bf16 on a CPU that emulates it, else None."""
    native = native_precisions()
    if "bf16" not in precisions or device != "cpu" or native is None or "bf16" in native:
        return None
    return (
        f"--precision bf16 is emulated on this CPU (no {' or '.join(BF16_FLAGS)} in "
        f"/proc/cpuinfo): its cells train about {EMULATED_BF16_SLOWDOWN} slower than in "
        "fp32 (`pggbench bench --precision bf16` measures it here); --precision fp32 is "
        "the fast one on this machine"
    )
