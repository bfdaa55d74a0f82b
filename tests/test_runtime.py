"""occlusion_cli.runtime.keep_freed_memory: frame-sized arrays freed and allocated again must
reuse memory instead of faulting fresh pages in (the cost it exists to remove)."""

from __future__ import annotations

import subprocess
import sys

import pytest

CHURN = """
import resource, sys
import numpy as np
if sys.argv[1] == "keep":
    from occlusion_cli.runtime import keep_freed_memory
    assert keep_freed_memory() and keep_freed_memory()  # idempotent
def frame():
    # what a frame does: several frame-sized arrays alive at once, written, then all freed
    # (together more than glibc's default trim threshold, so the heap top goes back)
    arrays = [np.full((307200, 3), float(i)) for i in range(4)]
    arrays.append(np.flatnonzero(arrays[0][:, 0] == 0.0))
    return sum(float(a[-1].sum()) for a in arrays)
for _ in range(3):
    frame()
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(20):
    frame()
print((resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) / 20)
"""


def faults_per_frame(mode: str) -> float:
    out = subprocess.run([sys.executable, "-c", CHURN, mode], capture_output=True, text=True, check=True)
    return float(out.stdout.strip())


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt: Linux only")
def test_freed_frame_arrays_are_reused_without_page_faults():
    # 4 x 7.4 + 2.5 MB a frame: about 7,800 pages if every array faults its pages in afresh
    kept = faults_per_frame("keep")
    assert kept < 50
    # and the default allocator does fault them (else this test proves nothing)
    assert faults_per_frame("default") > 10 * max(kept, 10)
