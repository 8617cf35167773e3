"""Measurement utilities shared by the benchmarks: a switchable clock, GEMM rates, peak memory, the
machine.

Speed is reported as ratios against a baseline measured in the same run (docs/benchmarks.md); these
helpers make the measurements comparable between harnesses.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import platform
import resource
import statistics
import time
from collections.abc import Callable

import torch

CLOCKS: dict[str, Callable[[], float]] = {"wall": time.perf_counter, "cpu": time.process_time}
_clock = CLOCKS["wall"]


def set_clock(name: str) -> None:
    """``wall`` (default) or ``cpu``: this process's CPU time, robust to other processes' load, but
    meaningful only with one thread (idle OpenMP threads spin and count)."""
    global _clock
    _clock = CLOCKS[name]


def now() -> float:
    """The current reading of the chosen clock (:func:`set_clock`)."""
    return _clock()


def timed(function: Callable[[], object]) -> float:
    start = _clock()
    function()
    return _clock() - start


def synchronizer(device: torch.device) -> Callable[[], None]:
    """``torch.cuda.synchronize`` on CUDA, else a no-op."""
    return torch.cuda.synchronize if device.type == "cuda" else lambda: None


def timed_on(device: torch.device, function: Callable[[], object]) -> float:
    """:func:`timed` with the device's queue drained before and after (CUDA kernels run
    asynchronously)."""
    synchronize = synchronizer(device)
    synchronize()
    return timed(lambda: (function(), synchronize()))


def peak_memory_on(device: torch.device, function: Callable[[], object]) -> tuple[int, str]:
    """Peak memory of ``function()``: on CUDA ``torch.cuda.max_memory_allocated`` after a reset,
    less what was allocated before; on the CPU :func:`peak_memory_growth`. Returns ``(bytes, how it
    was measured)``."""
    if device.type != "cuda":
        return peak_memory_growth(function)
    torch.cuda.synchronize(device)
    before = torch.cuda.memory_allocated(device)
    torch.cuda.reset_peak_memory_stats(device)
    function()
    torch.cuda.synchronize(device)
    return torch.cuda.max_memory_allocated(device) - before, "torch.cuda.max_memory_allocated"


def square_gemm_rate(dtype: torch.dtype, size: int = 1024, repeats: int = 3) -> float:
    """GFLOP/s of one ``size³`` matrix product ``x @ w.T`` in ``dtype`` (median of ``repeats``)."""
    generator = torch.Generator().manual_seed(0)
    x = torch.randn(size, size, generator=generator).to(dtype)
    w = torch.randn(size, size, generator=generator).to(dtype)
    with torch.inference_mode():
        x @ w.T
        seconds = statistics.median([timed(lambda: x @ w.T) for _ in range(repeats)])
    return 2 * size**3 / seconds / 1e9


def _rss_bytes() -> int:
    with open("/proc/self/statm") as statm:
        return int(statm.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def _reset_peak_rss() -> bool:
    """Reset the kernel's peak-RSS counter (VmHWM) of this process; False where not allowed."""
    try:
        with open("/proc/self/clear_refs", "w") as clear_refs:
            clear_refs.write("5")
        return True
    except OSError:
        return False


def _peak_rss_bytes() -> int:
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) * 1024
    raise RuntimeError("no VmHWM in /proc/self/status")


def peak_memory_growth(function: Callable[[], object]) -> tuple[int, str]:
    """Bytes by which the resident set's peak during ``function()`` exceeds the RSS before it, and
    how that was measured."""
    before = _rss_bytes()
    if _reset_peak_rss():
        function()
        return _peak_rss_bytes() - before, "VmHWM reset"
    function()
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 - before, "ru_maxrss"


def peak_memory_in_fresh_process(
    build: Callable[..., Callable[[], object]], *args: object
) -> tuple[int, str]:
    """:func:`peak_memory_growth` of the first call of ``build(*args)()``, in a freshly spawned
    process with this one's thread count: memory that earlier work in this process freed but kept
    (the allocator's) cannot hide or inflate it, so two functions measured this way compare alike.
    ``build`` (module level) and ``args`` must be picklable; ``build``'s own allocations (loading a
    model) come before the measurement."""
    with multiprocessing.get_context("spawn").Pool(1) as pool:
        grown, method = pool.apply(_first_call_growth, (build, args, torch.get_num_threads()))
    return grown, f"{method}, fresh process"


def _first_call_growth(
    build: Callable[..., Callable[[], object]], args: tuple, threads: int
) -> tuple[int, str]:
    torch.set_num_threads(threads)
    return peak_memory_growth(build(*args))


def machine_description() -> str:
    flags: set[str] = set()
    model_name = platform.processor() or "unknown CPU"
    with contextlib.suppress(OSError), open("/proc/cpuinfo") as cpuinfo:
        for line in cpuinfo:
            if line.startswith("model name"):
                model_name = line.split(":", 1)[1].strip()
            elif line.startswith("flags"):
                flags = set(line.split(":", 1)[1].split())
    relevant = sorted(
        f for f in flags if f.startswith(("avx512", "amx")) or f in {"avx2", "fma", "avx_vnni"}
    )
    bf16_units = bool(flags & {"avx512_bf16", "amx_bf16"})
    return (
        f"{model_name}, {os.cpu_count()} CPUs, torch {torch.__version__} with "
        f"{torch.get_num_threads()} threads, CPU capability "
        f"{torch.backends.cpu.get_cpu_capability()}; flags: {' '.join(relevant)}; bf16 matrix "
        f"units: {'yes' if bf16_units else 'no'} (oneDNN bf16 supported: "
        f"{torch.ops.mkldnn._is_mkldnn_bf16_supported()})"
    )
