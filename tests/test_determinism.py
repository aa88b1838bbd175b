"""Bitwise determinism of a plan's verdict: whatever the chunk, its position there, the device count, the ISA.

Each ISA and host device count runs in a subprocess (``tests/determinism_probe.py``),
since the vector ISA (``--xla_cpu_max_isa``) and the host device count are
fixed when JAX starts; the native one-device process runs both precisions.
Within one ISA and precision every metric must be bitwise equal across chunk
sizes 1, 2, 7, 64 and 512 and across 1 and 2 devices. Across ISAs equal bits
are not promised (AVX2 and up contract multiply-adds into FMAs, SSE4.2
cannot); the test reports how far apart they are and bounds it loosely.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tests.determinism_probe import CHUNKS, PROBES

ROOT = Path(__file__).resolve().parent.parent

# one xdist worker runs this module (--dist loadgroup): the probe subprocesses (`probe_runs`) run once, not
# once on each worker that a test of the module lands on
pytestmark = pytest.mark.xdist_group("determinism")


def _cpu_flags() -> set[str]:
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return set()
    for line in text.splitlines():
        if line.startswith("flags"):
            return set(line.split(":", 1)[1].split())
    return set()


def _lower_isas() -> list[str]:
    """The x86 ISAs below this CPU's best that it runs (its best is the native run)."""
    if platform.machine().lower() not in ("x86_64", "amd64"):
        return []
    flags = _cpu_flags()
    have = [isa for isa, flag in (("SSE4_2", "sse4_2"), ("AVX2", "avx2"), ("AVX512", "avx512f")) if flag in flags]
    return have[:-1]


def _processes():
    """(ISA, host devices, precisions) of each probe process: the ISA and the device count are fixed when JAX
    starts, the precision is not (one native process runs float32, then float64)."""
    procs = [("native", 1, ("float32", "float64")), ("native", 2, ("float32",))]
    return procs + [(isa, 1, ("float32",)) for isa in _lower_isas()]


def _configs():
    """(ISA, host devices, precision) of each probe run."""
    return [(isa, devices, precision) for isa, devices, precisions in _processes() for precision in precisions]


@pytest.fixture(scope="module")
def probe_runs(tmp_path_factory):
    """Every configuration's probe metrics, the subprocesses run two at a time (the next one starts as soon as
    either ends; the output goes to files, so a process that ends is never held up by a full pipe)."""
    env_base = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    folder = tmp_path_factory.mktemp("probes")
    procs, results = {}, {}
    pending = list(_processes())  # the one of two precisions first: it runs longest
    while pending or procs:
        while pending and len(procs) < 2:
            isa, devices, precisions = proc = pending.pop(0)
            flags = f"--xla_force_host_platform_device_count={devices}"
            if isa != "native":
                flags += f" --xla_cpu_max_isa={isa}"
            name = folder / f"{isa}-{devices}-{'-'.join(precisions)}"
            with open(f"{name}.out", "w") as out, open(f"{name}.err", "w") as err:
                procs[proc] = (
                    subprocess.Popen(
                        [sys.executable, "-m", "tests.determinism_probe", *precisions],
                        cwd=ROOT,
                        env={**env_base, "XLA_FLAGS": flags},
                        stdout=out,
                        stderr=err,
                    ),
                    name,
                    time.monotonic() + 600,
                )
        done = [proc for proc, (popen, _, deadline) in procs.items() if popen.poll() is not None]
        if not done:
            for popen, _, deadline in procs.values():
                if time.monotonic() > deadline:
                    popen.kill()
            time.sleep(0.2)
            continue
        for proc in done:
            _, name, _ = procs.pop(proc)
            out = Path(f"{name}.out").read_text()
            assert out, f"probe {proc} printed nothing: {Path(f'{name}.err').read_text()[-2000:]}"
            isa, devices, precisions = proc
            runs = json.loads(out)
            assert sorted(runs) == sorted(precisions), (proc, sorted(runs))
            results.update({(isa, devices, precision): runs[precision] for precision in precisions})
    return results


def _differences(a, b):
    return [(p, k) for p in a for k in a[p] if a[p][k] != b[p][k]]


@pytest.mark.parametrize("cfg", _configs(), ids=lambda c: f"{c[0]}-{c[1]}dev-{c[2]}")
def test_every_metric_is_bitwise_equal_across_chunk_sizes_and_positions(probe_runs, cfg):
    run = probe_runs[cfg]
    assert sorted(run, key=int) == [str(c) for c in CHUNKS]
    reference = run[str(CHUNKS[-1])]
    assert reference[str(PROBES[0])]["path_length"] > 1.0  # the plans really moved
    for size in CHUNKS:
        assert _differences(run[str(size)], reference) == [], f"chunk {size} differs from chunk {CHUNKS[-1]} ({cfg})"


def test_every_metric_is_bitwise_equal_on_one_and_two_devices(probe_runs):
    one, two = probe_runs[("native", 1, "float32")], probe_runs[("native", 2, "float32")]
    for size in CHUNKS:
        assert _differences(one[str(size)], two[str(size)]) == [], f"chunk {size}: 1 and 2 devices differ"


def test_isas_agree_to_within_the_contacts_sensitivity(probe_runs):
    """Across ISAs the bits may differ (FMA contraction); report by how much, bound it loosely."""
    lower = [cfg for cfg in probe_runs if cfg[0] != "native"]
    if not lower:
        pytest.skip("no lower x86 ISA to compare with on this CPU")
    native = probe_runs[("native", 1, "float32")][str(CHUNKS[-1])]
    for cfg in lower:
        other = probe_runs[cfg][str(CHUNKS[-1])]
        gaps = [abs(native[p]["final_distance"] - other[p]["final_distance"]) for p in native]
        same = sum(native[p] == other[p] for p in native)
        print(
            f"{cfg[0]} vs native: {same} of {len(native)} probes bitwise equal, final distance apart by "
            f"median {np.median(gaps):.3g} m, max {max(gaps):.3g} m"
        )
        # float32 rounding grows through contacts over 4 s: metres would mean a broken kernel, not FMA
        assert max(gaps) < 1.0
