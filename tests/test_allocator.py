"""The malloc settings of pardem/allocator.py (glibc)."""
import os
import platform
import subprocess
import sys

import pytest


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="the settings apply to glibc only")
def test_malloc_settings_keep_freed_pages_mapped():
    """pardem/allocator.py: after keep_freed_memory(), 60 MiB of freed 3 MiB arrays (a rebuild's
    pattern: many arrays freed and reallocated) is reused without page faults; with
    PARDEM_MALLOC_TUNING=0 glibc trims the freed heap, and the third round faults again."""
    probe = (
        "import resource, numpy as np\n"
        "from pardem.allocator import keep_freed_memory\n"
        "on = keep_freed_memory()\n"
        "def rebuild_like():\n"
        "    f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt\n"
        "    arrays = [np.empty(3 * 1024 * 1024 // 8) for _ in range(20)]\n"
        "    for a in arrays:\n"
        "        a.fill(1.0)\n"
        "    del arrays\n"
        "    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0\n"
        "rebuild_like(); rebuild_like()\n"
        "print(on, rebuild_like())\n")
    out = {}
    for flag in ("1", "0"):
        env = dict(os.environ, PARDEM_MALLOC_TUNING=flag)
        r = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, env=env, check=True,
                           cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
        on, faults = r.stdout.split()
        out[flag] = (on == "True", int(faults))
    assert out["1"][0] and not out["0"][0]
    assert out["1"][1] < 200          # the pages of the earlier rounds are reused
    assert out["0"][1] > 5000         # about 15 000 (60 MiB of 4 KiB pages) with glibc's defaults
