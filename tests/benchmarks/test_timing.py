"""benchmarks.timing's device helpers on the CPU (the CUDA branch: tests marked gpu)."""

import time
from functools import partial

import pytest
import torch

from benchmarks.timing import peak_memory_in_fresh_process, peak_memory_on, synchronizer, timed_on


def test_timed_on_the_cpu_measures_the_call():
    assert synchronizer(torch.device("cpu"))() is None
    seconds = timed_on(torch.device("cpu"), lambda: time.sleep(0.05))
    assert 0.05 <= seconds < 0.5


def test_cpu_peak_memory_sees_a_large_temporary():
    size = 200 * 2**20
    grown, method = peak_memory_on(torch.device("cpu"), lambda: torch.ones(size // 4).sum())
    assert method in ("VmHWM reset", "ru_maxrss")
    if method == "VmHWM reset":  # ru_maxrss is the whole process's peak: only a lower bound is sure
        assert size * 0.9 < grown < size * 1.5


def test_a_fresh_process_measures_the_first_call_whatever_this_process_freed_before():
    size = 200 * 2**20
    torch.ones(
        size // 4
    ).sum()  # freed here and possibly kept by this process's allocator: not seen there
    # allocate(n)() allocates n floats: built there, called once
    allocate = partial(partial, torch.ones)
    grown, method = peak_memory_in_fresh_process(allocate, size // 4)
    assert method.endswith("fresh process")
    if method.startswith("VmHWM reset"):
        assert size * 0.9 < grown < size * 1.5
    small, _ = peak_memory_in_fresh_process(allocate, 16)
    assert small < size * 0.1


@pytest.mark.gpu
def test_cuda_peak_memory_is_the_allocators_peak():
    if not torch.cuda.is_available():
        pytest.skip("no CUDA device")
    device = torch.device("cuda")
    grown, method = peak_memory_on(device, lambda: torch.ones(2**24, device=device).sum())
    assert method == "torch.cuda.max_memory_allocated" and grown >= 2**26
    assert timed_on(device, lambda: torch.ones(2**24, device=device).sum()) > 0
