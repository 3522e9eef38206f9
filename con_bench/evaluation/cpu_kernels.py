"""The platform a run names (an evaluation's results, a training's checkpoint): the machine, the
numeric libraries, and which vector instruction sets torch's CPU kernels run on.

One torch build picks its kernels by the CPU it finds: ATen's own (elementwise ops, reductions) by
``torch.backends.cpu.get_cpu_capability()``, capped by ``ATEN_CPU_CAPABILITY``, and oneDNN's (the
convolutions) by the CPU's widest instruction set, capped by ``ONEDNN_MAX_CPU_ISA``. AVX2 and
AVX-512 kernels round differently in the last bit; a stateful agent carries such a difference in its
memory until an action parts, thousands of steps on, so a run is reproducible task for task only on
the same levels, and the platform names them.
"""

from __future__ import annotations

import os
import platform
import sys

import numpy as np

# oneDNN's instruction-set names, coarsened to the levels whose fp32 kernels round differently.
_LEVELS = ("DEFAULT", "SSE41", "AVX", "AVX2", "AVX512")

IN_THIS_PROCESS = "in this process"


def platform_description(agent_torch: str | None = IN_THIS_PROCESS) -> str:
    """What a task-for-task re-run must match: the machine and the numeric libraries. ``agent_torch``:
    the torch version the agent's own process loaded (None: none), for an isolated agent; by default
    torch counts if this process loaded it (an agent run here)."""
    libraries = [f"python {platform.python_version()}", f"numpy {np.__version__}"]
    if agent_torch == IN_THIS_PROCESS:
        agent_torch = loaded_torch()
    if agent_torch is not None:
        libraries.append(f"torch {agent_torch}")
    return f"{platform.system()}-{platform.machine()}; " + ", ".join(libraries)


def loaded_torch() -> str | None:
    """The torch this process has loaded (None: none) and its kernel levels, e.g. ``2.13.0+cpu (AVX512)``."""
    torch = sys.modules.get("torch")
    version = getattr(torch, "__version__", None)  # None too for a module the agent put there itself
    if version is None:
        return None
    levels = kernel_levels(torch)
    return version if levels is None else f"{version} ({levels})"


def kernel_levels(torch) -> str | None:
    """One level where ATen and oneDNN agree (``AVX2``), both otherwise (``ATen AVX2, oneDNN AVX512``);
    None for a torch too old to say."""
    get_capability = getattr(getattr(getattr(torch, "backends", None), "cpu", None), "get_cpu_capability", None)
    if get_capability is None:
        return None
    aten = get_capability()
    if platform.machine().lower() not in ("x86_64", "amd64"):
        return aten  # oneDNN's x86 levels do not apply
    onednn = onednn_level(torch, os.environ.get("ONEDNN_MAX_CPU_ISA") or os.environ.get("DNNL_MAX_CPU_ISA"))
    return aten if onednn == aten else f"ATen {aten}, oneDNN {onednn}"


def onednn_level(torch, cap: str | None) -> str:
    """oneDNN's level: the CPU's widest, lowered to ``cap`` (an ``ONEDNN_MAX_CPU_ISA`` value) if set."""
    cpu = getattr(torch, "cpu", None)
    if getattr(cpu, "_is_avx512_supported", lambda: False)():
        hardware = "AVX512"
    elif getattr(cpu, "_is_avx2_supported", lambda: False)():
        hardware = "AVX2"
    else:
        hardware = "DEFAULT"
    if not cap or cap.upper() in ("ALL", "DEFAULT"):
        return hardware
    # AVX512_CORE_VNNI is AVX512, AVX2_VNNI is AVX2: the longest level name the cap starts with.
    capped = max((level for level in _LEVELS if cap.upper().startswith(level)), key=len, default=hardware)
    return min(capped, hardware, key=_LEVELS.index)
