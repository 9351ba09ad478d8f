"""The malloc settings of fits and trainings (:mod:`nerflocbench.allocator`): in force by
default on glibc (a freed 24 MiB tensor stays in the process for the next one), glibc's own
defaults with ``NERFLOCBENCH_MALLOC=system`` or the user's ``MALLOC_*`` variables. Each case
runs in a fresh interpreter: the settings belong to a process."""

import os
import platform
import subprocess
import sys

import pytest

PROBE = r"""
import sys
import torch
from nerflocbench.allocator import keep_freed_memory

def rss():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * 4096

applied = keep_freed_memory()
assert keep_freed_memory() is applied                      # once per process
x = torch.ones(6 << 20)                                     # 24 MiB, every page touched
before = rss()
del x
returned = before - rss()                                   # bytes given back to the kernel
print(applied, returned < (4 << 20))
"""

GLIBC = platform.system() == "Linux" and platform.libc_ver()[0] == "glibc"   # independent check


def _run(**env):
    full = {k: v for k, v in os.environ.items()
            if not k.startswith("MALLOC_") and k != "NERFLOCBENCH_MALLOC"}
    full.update(env)
    out = subprocess.run([sys.executable, "-c", PROBE], env=full, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return out.stdout.split()


@pytest.mark.skipif(not GLIBC, reason="the settings exist in glibc only")
def test_freed_memory_is_kept_for_reuse_by_default():
    assert _run() == ["True", "True"]


@pytest.mark.skipif(not GLIBC, reason="the settings exist in glibc only")
@pytest.mark.parametrize("env", [{"NERFLOCBENCH_MALLOC": "system"},
                                 {"MALLOC_TRIM_THRESHOLD_": "131072"}])
def test_the_user_can_keep_glibcs_defaults(env):
    # glibc then gives the freed block back at once (it was mmapped: above its threshold)
    assert _run(**env) == ["False", "False"]


def test_elsewhere_nothing_is_done(monkeypatch):
    from nerflocbench import allocator
    monkeypatch.setattr(allocator, "_applied", None)
    monkeypatch.setattr(allocator, "is_glibc", lambda: False)
    assert allocator.keep_freed_memory() is False
