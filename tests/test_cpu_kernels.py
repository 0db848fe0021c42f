"""The CPU kernel caps that make a seed train the same weights on any x86 machine (environment.md)."""

from __future__ import annotations

import os
import platform
import subprocess
import sys

import pytest

X86 = platform.machine().lower() in ("x86_64", "amd64")
SHOW = (
    "import os, uaf_mini; print(os.environ.get('ONEDNN_MAX_CPU_ISA'), os.environ.get('ATEN_CPU_CAPABILITY'))"
)


def _run(env):
    return subprocess.run([sys.executable, "-c", SHOW], env=env, capture_output=True, text=True, check=True)


@pytest.mark.skipif(not X86, reason="the caps name x86 instruction sets")
def test_importing_uaf_mini_caps_torch_s_kernels_at_avx2():
    env = {k: v for k, v in os.environ.items() if k not in ("ONEDNN_MAX_CPU_ISA", "ATEN_CPU_CAPABILITY")}
    assert _run(env).stdout.split() == ["AVX2", "avx2"]
    code = "import uaf_mini, torch; print(torch.backends.cpu.get_cpu_capability())"
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert done.stdout.strip().splitlines()[-1] in ("AVX2", "DEFAULT")  # never the AVX-512 kernels


def test_a_user_s_own_setting_is_kept():
    env = dict(os.environ, ONEDNN_MAX_CPU_ISA="AVX512_CORE", ATEN_CPU_CAPABILITY="default")
    assert _run(env).stdout.split() == ["AVX512_CORE", "default"]


def test_manifests_name_the_kernels():
    from uaf_mini.utils.manifest import make_manifest

    m = make_manifest("uaf x", "smoke", "seed 0", 1.0, sim_fingerprint=None)
    assert set(m["cpu_kernels"]) == {"ONEDNN_MAX_CPU_ISA", "ATEN_CPU_CAPABILITY"}
    if X86:
        assert m["cpu_kernels"]["ATEN_CPU_CAPABILITY"] is not None
