"""The haptic loop against the clock: is a live device loop possible?

    python benchmarks/bench_haptics.py --json

One JSON line per case, ``{"case", "haptic_rate_hz", "sim_seconds", "wall_s",
"realtime_factor", "compile_s", ...}``:

* ``device_plant``: the device alone (a 2-D stick, its plant substeps, the
  default hand following a minimum-jerk gesture into a sampled virtual
  wall) at 1 kHz, 10 kHz and 44.1 kHz;
* ``teleop_corridor``: the operator drives the first target of
  ``examples/corridor_train.toml`` through the device and the virtual
  coupling, the world (the train, its 1 ms step, the obstacles, the
  monitor) co-simulated in the same ``lax.scan`` at 1 kHz.

``wall_s`` is the median of ``--repeats`` runs of the compiled program
(compile apart, in ``compile_s``); ``realtime_factor`` is simulated seconds
per wall second. The issue's target: teleop at a 1 kHz haptic rate at least
10x faster than real time on a 2-core CPU.

Two cases of the live loop (``physplan haptics live``), each in a process
of its own (JAX's synchronous dispatch must be set before its first
computation, :func:`haptics.live.synchronous_dispatch`):

* ``dispatch``: the corridor's world (coupling, proxy, train, monitor) as
  one compiled call per sample against compiled blocks of
  ``planning.live.WORLD_BLOCK`` samples (the world's process runs the
  latter), and the device loop's numpy step (coupling and passivity
  controller): ``{"call_p50_us", "call_p99_us", "call_cpu_us",
  "block_per_sample_us", "block_cpu_per_sample_us", "device_step_p50_us",
  ...}``, calls spaced like the loop's, under real-time priority where
  permitted (this measurement decided the loop's architecture:
  :mod:`haptics.live`);
* ``live``: ``physplan haptics live --device sim:// --seconds 10`` at 1 kHz on
  the corridor: ``{"case": "live", "rate_hz", "seconds",
  "loop_jitter_p99_us", "deadline_miss_fraction", "world_realtime_factor",
  ...}`` with the misses split by cause (``deadline_misses_stolen``: those
  during the hypervisor's steal time) and the steal time (targets: p99
  jitter under 200 us, misses under 0.1 %).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from haptics import coupling, device, operator  # noqa: E402


def plant_case(rate, sim_seconds, repeats):
    dev = device.stick_2d(haptic_rate=rate)
    hand = operator.Hand()
    gesture = operator.minimum_jerk([[-2e-3, 0.0], [4e-3, 3e-3], [-2e-3, 0.0]], durations=[0.5, 0.5], dwell=0.2)
    times = np.append(gesture.times, sim_seconds)
    gesture = operator.recorded(times, np.vstack([gesture.positions, gesture.positions[-1:]]))
    g = jnp.asarray(gesture.sample(rate, sim_seconds), jnp.float32)
    wall = coupling.VirtualWall(stiffness=0.5 * float(dev.max_passive_stiffness()[0]))

    def run(gs):
        *_, tr = coupling.cosimulate(dev, wall, gs, hand=hand, record=lambda out, info: out["felt_force"])
        return tr

    t0 = time.perf_counter()
    compiled = jax.jit(run).lower(g).compile()
    compile_s = time.perf_counter() - t0
    walls = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(g))
        walls.append(time.perf_counter() - t0)
    w = statistics.median(walls)
    return {
        "case": "device_plant",
        "device": dev.name,
        "haptic_rate_hz": rate,
        "substeps": dev.substeps,
        "sim_seconds": sim_seconds,
        "wall_s": round(w, 4),
        "realtime_factor": round(sim_seconds / w, 1),
        "compile_s": round(compile_s, 2),
        "runs": [round(x, 4) for x in walls],
    }


def teleop_case(repeats):
    from planning import scenario, teleop
    from planning.world import build_world

    world = build_world(scenario.load(ROOT / "examples" / "corridor_train.toml"))
    results = [teleop.teleop(world) for _ in range(repeats)]
    walls = [r.wall_s for r in results]
    w = statistics.median(walls)
    sim = float(results[0].trace["time"][-1])
    m = results[0].metrics
    return {
        "case": "teleop_corridor",
        "device": results[0].device.name,
        "haptic_rate_hz": results[0].device.haptic_rate,
        "world_dt_s": world.dt,
        "sim_seconds": round(sim, 3),
        "wall_s": round(w, 3),
        "realtime_factor": round(sim / w, 1),
        "compile_s": round(statistics.median(r.compile_s for r in results), 2),
        "success": bool(m["success"]),
        "time_to_goal": m["time_to_goal"],
        "max_felt_force_n": round(results[0].summary()["max_felt_force_n"], 4),
        "runs": [round(x, 3) for x in walls],
    }


class _Ahead:
    """The world ahead's arrays without its process: what the device side's step reads and writes."""

    def __init__(self, n, n_dof, dtype):
        self.anchors = np.zeros((n, n_dof), dtype)
        self.readings = np.zeros((n, n_dof), dtype)

    def send(self, k, reading):
        self.readings[k] = reading

    def published(self):
        return len(self.anchors)


def dispatch_case(calls=3000):
    """The world's compiled calls, one sample against a block, and the device loop's numpy step.

    Run with synchronous dispatch, under real-time priority where permitted; calls spaced as the loop's
    are (1 ms a sample, a block every ``WORLD_BLOCK`` ms). ``*_cpu_us``: the calling thread's CPU time.
    """
    from haptics import live as live_lib
    from planning import live, scenario, teleop
    from planning.world import build_world

    world = build_world(scenario.load(ROOT / "examples" / "corridor_train.toml"))
    dev = device.stick_2d()
    coup, ws = teleop.default_coupling(world, dev, teleop.default_workspace(world, dev))
    lw = live.LiveWorld(world, dev, ws, coup)
    block = live.WORLD_BLOCK
    zero = np.zeros(2, np.float32)
    fn = jax.jit(lw.block, donate_argnums=0)
    rows = {}
    with live_lib.realtime():
        for size, n_calls in ((1, calls), (block, calls // block)):
            st, last = lw.world_init(zero), jax.numpy.asarray(zero)
            rs = np.zeros((size, 2), np.float32)
            for _ in range(3):
                st, last, out = fn(st, rs, last, size)
            wall, cpu = [], []
            for _ in range(n_calls):
                t0, c0 = time.perf_counter(), time.thread_time()
                st, last, out = fn(st, rs, last, size)
                np.asarray(out)
                wall.append(1e6 * (time.perf_counter() - t0))
                cpu.append(1e6 * (time.thread_time() - c0))
                end = t0 + size * 1e-3
                while time.perf_counter() < end:
                    pass
            rows[size] = (statistics.median(wall), float(np.percentile(wall, 99)), statistics.median(cpu))
        side = live.DeviceSide(lw, _Ahead(calls, 2, np.float32), zero)
        state, wall = side.state, []
        for k in range(calls):
            r = np.full(2, 1e-6 * (k % 7), np.float32)
            t0 = time.perf_counter()
            state, _ = side.step(state, r, zero)
            wall.append(1e6 * (time.perf_counter() - t0))
    one, blk = rows[1], rows[block]
    return {
        "case": "dispatch",
        "calls": calls,
        "call_p50_us": round(one[0], 1),
        "call_p99_us": round(one[1], 1),
        "call_cpu_us": round(one[2], 1),
        "block": block,
        "block_p50_us": round(blk[0], 1),
        "block_p99_us": round(blk[1], 1),
        "block_per_sample_us": round(blk[0] / block, 1),
        "block_cpu_per_sample_us": round(blk[2] / block, 1),
        "device_step_p50_us": round(statistics.median(wall), 1),
        "device_step_p99_us": round(float(np.percentile(wall, 99)), 1),
    }


def live_case(seconds=10.0):
    """``physplan haptics live --device sim://`` for ``seconds`` at 1 kHz on the corridor: its loop figures."""
    import subprocess
    import tempfile

    with tempfile.TemporaryDirectory() as folder:
        cmd = [sys.executable, "-m", "planning", "haptics", "live", str(ROOT / "examples" / "corridor_train.toml")]
        cmd += ["--device", "sim://", "--seconds", str(seconds), "--out", folder]
        proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
        if proc.returncode != 0:
            raise RuntimeError(f"physplan haptics live failed: {proc.stderr}")
        stats = json.loads((Path(folder) / "live.json").read_text())["live"]
    row = {"case": "live", "rate_hz": stats["rate_hz"], "seconds": seconds}
    keys = (
        "loop_jitter_p99_us",
        "deadline_miss_fraction",
        "world_realtime_factor",
        "deadline_misses",
        "deadline_misses_by_loop",
        "deadline_misses_by_device",
        "deadline_misses_by_scheduling",
        "deadline_misses_by_world",
        "deadline_misses_stolen",
        "deadline_miss_fraction_unstolen",
        "steal_ms",
        "loop_jitter_p50_us",
        "loop_jitter_max_us",
        "latency_p50_us",
        "latency_p99_us",
        "step_p50_us",
        "step_p99_us",
        "stale_readings",
        "realtime_priority",
        "world_realtime_priority",
        "world_block",
        "world_lag",
        "world_block_p99_us",
        "world_late_ticks",
    )
    row.update({k: round(stats[k], 4) if isinstance(stats[k], float) else stats[k] for k in keys})
    return row


def _in_subprocess(case):
    import subprocess

    proc = subprocess.run(
        [sys.executable, __file__, "--only", case, "--json"], capture_output=True, text=True, cwd=ROOT, check=True
    )
    return [json.loads(line) for line in proc.stdout.splitlines() if line.startswith("{")]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", action="store_true", help="JSON lines only")
    p.add_argument("--repeats", type=int, default=5, help="runs per case (median)")
    p.add_argument("--sim-seconds", type=float, default=10.0, help="simulated seconds of the plant cases")
    p.add_argument("--only", choices=("plant", "teleop", "dispatch", "live"), help="one case")
    p.add_argument("--live-seconds", type=float, default=10.0, help="seconds of the live case (default 10)")
    args = p.parse_args(argv)
    if args.only == "dispatch":
        from haptics import live as live_lib

        live_lib.synchronous_dispatch()  # this process's first computation is still to come
        rows = [dispatch_case()]
    elif args.only == "live":
        rows = [live_case(args.live_seconds)]
    else:
        rows = []
        if args.only in (None, "plant"):
            rows += [plant_case(rate, args.sim_seconds, args.repeats) for rate in (1000.0, 10000.0, 44100.0)]
        if args.only in (None, "teleop"):
            rows.append(teleop_case(args.repeats))
        if args.only is None:
            rows += _in_subprocess("dispatch") + [live_case(args.live_seconds)]
    for row in rows:
        if args.json:
            print(json.dumps(row), flush=True)
        elif row["case"] == "dispatch":
            print(
                f"dispatch: the world one sample a call {row['call_p50_us']} us (p99 {row['call_p99_us']}), "
                f"{row['block_per_sample_us']} us a sample in blocks of {row['block']}; the device loop's step "
                f"{row['device_step_p50_us']} us (p99 {row['device_step_p99_us']})",
                flush=True,
            )
        elif row["case"] == "live":
            print(
                f"live sim:// {row['seconds']} s at {row['rate_hz']:.0f} Hz: "
                f"jitter p99 {row['loop_jitter_p99_us']} us, "
                f"misses {100 * row['deadline_miss_fraction']:.3f} % ({row['deadline_misses_by_loop']} by the loop, "
                f"{row['deadline_misses_stolen']} during the hypervisor's steal), "
                f"world {row['world_realtime_factor']}x real time",
                flush=True,
            )
        else:
            print(
                f"{row['case']:16s} {row['haptic_rate_hz']:8.0f} Hz  {row['sim_seconds']:6.1f} s simulated in "
                f"{row['wall_s']:.3f} s: {row['realtime_factor']:.1f}x real time (compile {row['compile_s']} s)",
                flush=True,
            )


if __name__ == "__main__":
    main()
