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


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", action="store_true", help="JSON lines only")
    p.add_argument("--repeats", type=int, default=5, help="runs per case (median)")
    p.add_argument("--sim-seconds", type=float, default=10.0, help="simulated seconds of the plant cases")
    args = p.parse_args(argv)
    rows = [plant_case(rate, args.sim_seconds, args.repeats) for rate in (1000.0, 10000.0, 44100.0)]
    rows.append(teleop_case(args.repeats))
    for row in rows:
        if args.json:
            print(json.dumps(row), flush=True)
        else:
            print(
                f"{row['case']:16s} {row['haptic_rate_hz']:8.0f} Hz  {row['sim_seconds']:6.1f} s simulated in "
                f"{row['wall_s']:.3f} s: {row['realtime_factor']:.1f}x real time (compile {row['compile_s']} s)",
                flush=True,
            )


if __name__ == "__main__":
    main()
