"""The ``physplan`` command line (also ``python -m planning``).

``physplan evaluate [SCENARIO]``: roll out a batch of target placements and judge them;
``physplan check SCENARIO``: validate a scenario and describe its world;
``physplan tune SCENARIO``: move the target placements until the vehicle passes;
``physplan render SCENARIO --out FILE``: draw the world and its rollouts;
``physplan haptics analyze | teleop | tune-gains``: the force-feedback device
(:mod:`planning.haptics_cli`).

Exit status: 0 when the command completed (whatever the plans' success), 2 for
bad input (a scenario, a placements file, an option; the message names the
file, the key and the problem), 1 for an internal error.

Memory: every command that builds a world takes ``--max-memory SIZE`` (bytes,
or ``8G``, ``512M``: :func:`mass_net.memory.parse_size`; default half this
machine's memory), one budget for the terrain, the contact tables, a chunk of
plans and the recorded frames, each estimated before it is allocated; what
does not fit is refused with exit status 2, naming the key or option to change.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import hashlib
import io
import json
import math
import os
import shutil
import sys
import tempfile
import time
from importlib import resources
from pathlib import Path

import numpy as np

__all__ = ["BadInput", "add_memory_option", "main", "make_world", "memory_budget"]

EXIT_OK, EXIT_INTERNAL, EXIT_BAD_INPUT = 0, 1, 2
DEFAULT_SCENARIO = "corridor_train.toml"


class BadInput(Exception):
    """Bad input from the user: printed as ``physplan: error: <message>``, exit status 2."""


# -- files -----------------------------------------------------------------------------------------


def atomic_write(path, data: bytes | str) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder and ``os.replace``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data.encode() if isinstance(data, str) else data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def _json_clean(value):
    """NaN and Inf become ``null``: JSON has no such numbers."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_clean(v) for v in value]
    return value


def load_placements(path, n_subgoals):
    """Placements ``(n_plans, n_subgoals, 2)`` from ``.npy``, ``.npz`` (key ``placements``) or ``.json``."""
    path = Path(path)
    if not path.is_file():
        raise BadInput(f"{path}: placements file not found")
    try:
        if path.suffix == ".npy":
            arr = np.load(path, allow_pickle=False)
        elif path.suffix == ".npz":
            with np.load(path, allow_pickle=False) as data:
                if "placements" not in data:
                    raise BadInput(f"{path}: no array 'placements' (found {sorted(data.files)})")
                arr = data["placements"]
        elif path.suffix == ".json":
            raw = json.loads(path.read_text())
            if isinstance(raw, dict):
                if "placements" not in raw:
                    raise BadInput(f"{path}: key 'placements' missing (found {sorted(raw)})")
                raw = raw["placements"]
            arr = np.asarray(raw, dtype=np.float64)
        else:
            raise BadInput(f"{path}: placements must be .npy, .npz or .json, not '{path.suffix}'")
    except BadInput:
        raise
    except (ValueError, OSError, json.JSONDecodeError) as err:
        raise BadInput(f"{path}: cannot read placements: {err}") from None
    arr = np.asarray(arr)
    if not np.issubdtype(arr.dtype, np.number):
        raise BadInput(f"{path}: placements must be numbers, found dtype {arr.dtype}")
    arr = arr.astype(np.float64)
    if arr.ndim == 2 and n_subgoals == 1 and arr.shape[1] == 2:
        arr = arr[:, None, :]
    if arr.ndim != 3 or arr.shape[1:] != (n_subgoals, 2) or arr.shape[0] == 0:
        raise BadInput(
            f"{path}: placements must have shape (n_plans, {n_subgoals}, 2) for {n_subgoals} subgoal(s), "
            f"found {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        bad = int(np.argwhere(~np.isfinite(arr))[0][0])
        raise BadInput(f"{path}: placement {bad} is not finite")
    return arr


def _scenario_path(arg):
    if arg is not None:
        return Path(arg)
    return Path(str(resources.files("planning").joinpath("data", DEFAULT_SCENARIO)))


def _load_scenario(arg):
    from planning import scenario as scenario_lib

    try:
        return scenario_lib.load(_scenario_path(arg))
    except scenario_lib.ScenarioError as err:
        raise BadInput(str(err)) from None


def _enable_precision(scn):
    """float64 scenarios need JAX's x64 mode, switched on before anything is built."""
    if scn.sim.precision == "float64":
        import jax

        jax.config.update("jax_enable_x64", True)


def add_memory_option(parser) -> None:
    """The ``--max-memory SIZE`` option of a command that builds a world (read by :func:`memory_budget`)."""
    parser.add_argument(
        "--max-memory",
        metavar="SIZE",
        help="memory budget: bytes, or with a suffix K, M, G, T (powers of 1024) such as 8G "
        "(default: half this machine's memory)",
    )


def memory_budget(args):
    """The :class:`~mass_net.memory.Budget` of ``--max-memory`` (a bad size is :class:`BadInput`)."""
    from mass_net import memory

    text = getattr(args, "max_memory", None)
    if text is None:
        return memory.default_budget(option="--max-memory")
    try:
        return memory.Budget(memory.parse_size(text), source=f"--max-memory {text}", option="--max-memory")
    except ValueError as err:
        raise BadInput(f"--max-memory: {err}") from None


def make_world(scn, path, budget):
    """:func:`planning.world.build_world` under ``budget``; a :class:`~planning.world.WorldError` is BadInput."""
    from planning.world import WorldError, build_world

    _enable_precision(scn)
    try:
        return build_world(scn, memory_budget=budget)
    except WorldError as err:
        raise BadInput(f"{path}: {err}") from None


def _require(budget, estimate, what, option, advice, path):
    """Refuse a run whose ``estimate`` bytes do not fit beside the world: BadInput naming ``option``."""
    from mass_net import memory

    try:
        budget.require(estimate, what, advice)
    except memory.OverBudget as err:
        raise BadInput(f"{path}: {option}: {err}") from None


def _require_records(ev, n_plans, path, *, copies, what):
    """Refuse recorded frames of ``n_plans`` plans that would not fit (``copies`` of them held at once)."""
    if ev.record_every is None:
        return
    w = ev.world
    n_records = ev.n_samples // ev.record_every
    frame = len(w.vehicle.masses) * w.dim * np.dtype(w.dtype).itemsize
    _require(
        w.memory_budget,
        copies * n_plans * n_records * frame,
        f"{what}: {n_plans:,} plans x {n_records:,} frames of {len(w.vehicle.masses)} masses",
        "--record-every",
        "raise --record-every or run fewer plans",
        path,
    )


def placements_from_args(args, scn):
    """The placements the options ask for: a file, a random sample, a grid, or the scenario's own."""
    base = scn.placements
    chosen = [bool(args.placements), args.sample is not None, args.grid is not None]
    if sum(chosen) > 1:
        raise BadInput("choose one of --placements, --sample and --grid")
    if args.placements:
        return load_placements(args.placements, base.shape[0])
    if args.sample is not None:
        if args.sample < 1:
            raise BadInput(f"--sample must be at least 1, got {args.sample}")
        rng = np.random.default_rng(args.seed)
        return base[None] + args.spread * rng.standard_normal((args.sample, *base.shape))
    if args.grid is not None:
        nx, ny = args.grid
        if nx < 1 or ny < 1:
            raise BadInput(f"--grid needs positive counts, got {nx} {ny}")
        if not 0 <= args.subgoal < base.shape[0]:
            raise BadInput(f"--subgoal must be in 0..{base.shape[0] - 1}, got {args.subgoal}")
        cx, cy = base[args.subgoal]
        xs = np.linspace(cx - args.spread, cx + args.spread, nx) if nx > 1 else np.array([cx])
        ys = np.linspace(cy - args.spread, cy + args.spread, ny) if ny > 1 else np.array([cy])
        out = np.repeat(base[None], nx * ny, axis=0)
        gx, gy = np.meshgrid(xs, ys)  # row-major: y slowest
        out[:, args.subgoal, 0] = gx.ravel()
        out[:, args.subgoal, 1] = gy.ravel()
        return out
    return base[None]


# -- evaluate --------------------------------------------------------------------------------------


def _fingerprint(scn, placements, record_every, ensemble=None):
    """What a results file's plans depend on. Not the batch size: a plan's bits do not (``Evaluator``).

    ``ensemble``: ``(n, seed, min_success_probability)`` of an ensemble run, or ``None``.
    """
    from planning import scenario as scenario_lib

    h = hashlib.sha256()
    h.update(json.dumps(scenario_lib.to_dict(scn), sort_keys=True, default=str).encode())
    h.update(np.ascontiguousarray(placements, np.float64).tobytes())
    h.update(f"{record_every}".encode())
    if ensemble is not None:
        h.update(f"ensemble:{ensemble}".encode())
    return h.hexdigest()[:16]


def _flat_row(plan):
    row = {}
    for key, value in plan.items():
        if key == "placement":
            for i, (x, y) in enumerate(value):
                row[f"placement_{i}_x"], row[f"placement_{i}_y"] = x, y
        elif key == "flags":
            row[key] = ";".join(value)
        elif key == "failures":  # an ensemble's failure counts
            row[key] = ";".join(f"{kind}={count}" for kind, count in value.items())
        else:
            row[key] = "" if value is None else value
    return row


def _csv_text(plans):
    buf = io.StringIO()
    rows = [_flat_row(p) for p in plans]
    writer = csv.DictWriter(buf, fieldnames=list(rows[0]))
    writer.writeheader()
    writer.writerows(rows)
    return buf.getvalue()


def _ensemble_table(summary, wall_s, sim_s):
    p = summary["success_probability"]
    n = summary["n_plans"]
    lines = [
        f"plans            {n}, each in {summary['n_samples']} sampled worlds",
        f"success          {summary['n_success']} of {n} plans with P(success) >= "
        f"{summary['min_success_probability']:g}",
        f"P(success)       median {p['median']:.3f}, mean {p['mean']:.3f}, min {p['min']:.3f}, max {p['max']:.3f}",
        "P(success) histogram "
        + " ".join(f"[{lo:.1f},{hi:.1f}{']' if hi == 1.0 else ')'}:{c}" for lo, hi, c in _bins(p["histogram"])),
    ]
    for reason, count in summary["failures"].items():
        lines.append(f"failed: {reason:<32s} {count} rollouts")
    rollouts = n * summary["n_samples"]
    lines.append(
        f"wall {wall_s:.1f} s for {rollouts} rollouts x {sim_s:g} s simulated "
        f"({rollouts / max(wall_s, 1e-9):.1f} rollouts/s)"
    )
    return "\n".join(lines)


def _bins(histogram):
    edges = histogram["edges"]
    return [(edges[i], edges[i + 1], c) for i, c in enumerate(histogram["counts"]) if c]


def _summary_table(summary, wall_s, sim_s):
    lines = [
        f"plans            {summary['n_plans']}",
        f"success rate     {summary['success_rate']:.3f} ({summary['n_success']} of {summary['n_plans']})",
    ]
    if summary.get("median_time_to_goal") is not None:
        lines.append(f"time to goal     {summary['median_time_to_goal']:.2f} s (median of the successes)")
    lines.append(f"subgoals reached {summary['mean_subgoals_reached']:.2f} (mean)")
    lines.append(f"collision rate   {summary['collision_rate']:.3f}")
    lines.append(f"diverged         {summary['diverged']}")
    for reason, count in summary["failures"].items():
        lines.append(f"failed: {reason:<32s} {count}")
    lines.append(
        f"wall {wall_s:.1f} s for {summary['n_plans']} x {sim_s:g} s simulated "
        f"({summary['n_plans'] / max(wall_s, 1e-9):.1f} plans/s)"
    )
    return "\n".join(lines)


def _ensemble_of(args, world, path):
    """The :class:`~planning.ensemble.Ensemble` that ``--ensemble`` asks for, or ``None``."""
    if args.ensemble is None:
        return None
    from planning.ensemble import Ensemble
    from planning.world import WorldError

    try:
        return Ensemble.sample(world, args.ensemble, args.ensemble_seed)
    except WorldError as err:
        raise BadInput(f"{path}: {err}") from None


def cmd_evaluate(args):
    from tqdm import tqdm

    from planning.ensemble import summarize_ensemble
    from planning.evaluate import Evaluator
    from planning.metrics import summarize

    budget = memory_budget(args)
    path = _scenario_path(args.scenario)
    scn = _load_scenario(args.scenario)
    placements = placements_from_args(args, scn)
    if args.resume and not args.out:
        raise BadInput("--resume needs --out: the results file to continue")
    if args.batch_size < 1:
        raise BadInput(f"--batch-size must be at least 1, got {args.batch_size}")
    if args.record_every is not None and not args.record_every > 0:
        raise BadInput(f"--record-every must be positive, got {args.record_every}")
    _check_ensemble_options(args, scn, path)
    if args.ensemble is not None and args.trajectories:
        raise BadInput("--trajectories records nominal rollouts only; drop --ensemble to record them")
    record_every = args.record_every if args.trajectories else None
    if args.trajectories and record_every is None:
        record_every = 0.1
    world = make_world(scn, path, budget)
    ensemble = _ensemble_of(args, world, path)
    n = placements.shape[0]
    worlds = 1 if ensemble is None else ensemble.n
    ev = Evaluator(
        world,
        batch_size=min(args.batch_size, n * worlds),
        record_every=record_every,
        ensemble=ensemble,
        min_success_probability=args.min_success_probability,
    )
    advice = "lower --batch-size" + (" or raise --record-every" if record_every else "")
    chunk = f"a chunk of {ev.batch_size:,} plans ({ev.lanes:,} rollouts)"
    _require(world.memory_budget, ev.memory_estimate(), chunk, "--batch-size", advice, path)
    # --trajectories: at the end the chunks are read back, concatenated and compressed (at most their size)
    _require_records(ev, n, path, copies=3, what="--trajectories")
    setting = None if ensemble is None else (ensemble.n, args.ensemble_seed, args.min_success_probability)
    fingerprint = _fingerprint(scn, placements, record_every, setting)
    summarize_plans = summarize if ensemble is None else lambda ps: summarize_ensemble(ps, ev.min_success_probability)
    plans = []
    out = Path(args.out) if args.out else None
    if args.resume and out.exists():
        try:
            previous = json.loads(out.read_text())
        except (OSError, json.JSONDecodeError) as err:
            raise BadInput(f"{out}: cannot resume from it: {err}") from None
        if previous.get("fingerprint") != fingerprint:
            raise BadInput(
                f"{out}: was written for another scenario, placements, recording or ensemble "
                f"(fingerprint {previous.get('fingerprint')} != {fingerprint}); remove it or drop --resume"
            )
        plans = previous["plans"]
    parts = Path(str(args.trajectories) + ".parts") if args.trajectories else None
    if parts and not args.resume and parts.exists():
        shutil.rmtree(parts)
    if parts and parts.exists():  # a chunk whose plans did not reach the results file runs again
        for stale in parts.glob("chunk_*.npz"):
            if int(stale.stem.split("_")[1]) >= len(plans):
                stale.unlink()
    t0 = time.perf_counter()
    bar = tqdm(total=n, initial=len(plans), unit="plan", disable=args.quiet, file=sys.stderr, dynamic_ncols=True)

    def document(done):
        doc = {
            "scenario": scn.name,
            "scenario_file": str(path),
            "n_plans": n,
            "complete": done,
            "fingerprint": fingerprint,
            "batch_size": ev.batch_size,
            "sim_seconds": ev.simulated_seconds,
        }
        if ensemble is not None:
            doc["ensemble"] = {"n_samples": ensemble.n, "seed": args.ensemble_seed, "rollouts_per_chunk": ev.lanes}
        return {**doc, "summary": summarize_plans(plans), "plans": plans}

    for lo in range(len(plans), n, ev.batch_size):  # resumable with another --batch-size
        metrics, records = ev.chunk(placements[lo : lo + ev.batch_size])
        for i, m in enumerate(metrics):
            m["index"] = lo + i
        plans = plans[:lo] + [{"index": m.pop("index"), **m} for m in metrics]
        if parts is not None:
            parts.mkdir(parents=True, exist_ok=True)
            buf = io.BytesIO()
            np.savez(buf, positions=records.in_file_frame(), time=records.time, masses=records.masses)
            atomic_write(parts / f"chunk_{lo:08d}.npz", buf.getvalue())
        if out is not None:
            atomic_write(out, json.dumps(_json_clean(document(False)), indent=1))
        bar.set_postfix(success=f"{summarize_plans(plans)['success_rate']:.2f}")
        bar.update(len(metrics))
    bar.close()
    wall = time.perf_counter() - t0
    result = document(True)
    if out is not None:
        atomic_write(out, json.dumps(_json_clean(result), indent=1))
    if args.csv:
        atomic_write(args.csv, _csv_text(plans))
    if parts is not None:
        chunks = sorted(parts.glob("chunk_*.npz"))
        loaded = [np.load(c) for c in chunks]
        buf = io.BytesIO()
        np.savez_compressed(
            buf,
            positions=np.concatenate([d["positions"] for d in loaded]),
            time=loaded[0]["time"],
            masses=loaded[0]["masses"],
            placements=placements,
            success=np.array([p["success"] for p in plans]),
        )
        atomic_write(args.trajectories, buf.getvalue())
        shutil.rmtree(parts)
    print(f"{scn.name}: {path}")
    table = _summary_table if ensemble is None else _ensemble_table
    print(table(result["summary"], wall, ev.simulated_seconds))
    if ev.compile_s is not None:
        print(f"compile {ev.compile_s:.1f} s (included)")
    return EXIT_OK


def cmd_check(args):
    budget = memory_budget(args)
    path = _scenario_path(args.scenario)
    scn = _load_scenario(args.scenario)
    world = make_world(scn, path, budget)
    print(f"{path}: valid (schema {scn.schema})")
    print(world.describe())
    return EXIT_OK


def cmd_render(args):
    from planning import render
    from planning.evaluate import Evaluator

    budget = memory_budget(args)
    path = _scenario_path(args.scenario)
    scn = _load_scenario(args.scenario)
    placements = placements_from_args(args, scn)
    if args.batch_size < 1:
        raise BadInput(f"--batch-size must be at least 1, got {args.batch_size}")
    if not args.record_every > 0:
        raise BadInput(f"--record-every must be positive, got {args.record_every}")
    world = make_world(scn, path, budget)
    ev = Evaluator(world, batch_size=min(args.batch_size, placements.shape[0]), record_every=args.record_every)
    chunk = f"a chunk of {ev.batch_size:,} plans ({ev.lanes:,} rollouts)"
    _require(world.memory_budget, ev.memory_estimate(), chunk, "--batch-size", "lower --batch-size", path)
    # every plan's frames are kept for the drawing, each copied once out of its chunk
    _require_records(ev, placements.shape[0], path, copies=2, what="the frames to draw")
    metrics, records = ev.evaluate(placements)
    try:
        written = render.render(world, args.out, metrics=metrics, records=records, placements=placements)
    except ValueError as err:
        raise BadInput(f"{args.out}: {err}") from None
    print(f"wrote {written}")
    return EXIT_OK


def cmd_tune(args):
    from tqdm import tqdm

    from planning import scenario as scenario_lib
    from planning import tune as tune_lib

    budget = memory_budget(args)
    path = _scenario_path(args.scenario)
    scn = _load_scenario(args.scenario)
    if args.starts is not None and args.starts < 1:
        raise BadInput(f"--starts must be at least 1, got {args.starts}")
    if args.iters is not None and args.iters < 1:
        raise BadInput(f"--iters must be at least 1, got {args.iters}")
    _check_ensemble_options(args, scn, path)
    initial = None
    if args.initial:
        initial = load_placements(args.initial, scn.placements.shape[0])[0]
    iters = args.iters or scn.tune.iters
    bar = tqdm(total=iters, unit="iter", disable=args.quiet, file=sys.stderr, dynamic_ncols=True)

    def progress(entry):
        best = entry["best_success_probability"]
        shown = f"P={best:.2f}" if args.ensemble else ("yes" if best >= 1.0 else "no")
        iterate = f"{entry['success_rate']:.2f}"
        bar.set_postfix(best_loss=f"{entry['best_loss']:.4g}", best_success=shown, iterate=iterate)
        bar.update(1)

    _enable_precision(scn)
    try:  # an unstable or too large world is refused (WorldError, a ValueError) before any compile
        result = tune_lib.tune(
            scn,
            method=args.method,
            starts=args.starts,
            iters=args.iters,
            seed=args.seed,
            initial=initial,
            progress=progress,
            stop_on_success=args.until_success,
            ensemble=args.ensemble,
            ensemble_seed=args.ensemble_seed,
            min_success_probability=args.min_success_probability,
            memory_budget=budget,
        )
    except ValueError as err:
        raise BadInput(f"{path}: {err}") from None
    bar.close()
    report = result.report()
    if args.report:
        atomic_write(args.report, json.dumps(_json_clean(report), indent=1))
    if args.out:
        try:
            scenario_lib.dump(scn, args.out, placements=np.asarray(result.best_placement))
        except scenario_lib.ScenarioError as err:
            raise BadInput(str(err)) from None
    if args.plot:
        tune_lib.plot_history([result], args.plot)
    m = result.best_metrics
    print(f"{scn.name}: {path}")
    print(
        f"{result.method}: {result.starts} starts x {result.iters} iterations, {result.rollouts} rollouts, "
        f"{result.wall_s:.1f} s (compile {result.compile_s:.1f} s); rejected iterates: {result.rejected}"
    )
    print(
        f"best placement {np.round(result.best_placement, 3).tolist()}: "
        + ("success" if result.success else f"no success ({m['failure']})")
    )
    if result.first_success_rollouts is not None:
        print(f"first success after {result.first_success_rollouts} rollouts, {result.first_success_wall_s:.1f} s")
    if args.out:
        print(f"wrote {args.out} (physplan evaluate runs it as is)")
    return EXIT_OK


# -- parser ----------------------------------------------------------------------------------------


def _placement_options(p):
    p.add_argument("--placements", metavar="FILE", help="placements (n_plans, n_subgoals, 2): .npy, .npz or .json")
    p.add_argument("--sample", type=int, metavar="N", help="N random placements around the scenario's")
    p.add_argument("--spread", type=float, default=1.0, metavar="M", help="std (sample) or half range (grid), m")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="seed of --sample")
    p.add_argument("--grid", type=int, nargs=2, metavar=("NX", "NY"), help="a grid of placements of one subgoal")
    p.add_argument("--subgoal", type=int, default=0, metavar="I", help="the subgoal --grid moves (default 0)")
    p.add_argument("--batch-size", type=int, default=256, metavar="B", help="plans per compiled chunk")


def _ensemble_options(p, what, success):
    p.add_argument("--ensemble", type=int, metavar="N", help=what)
    p.add_argument("--ensemble-seed", type=int, default=0, metavar="S", help="seed of the sampled worlds (default 0)")
    helped = f"with --ensemble, {success} (default 0.9)"
    p.add_argument("--min-success-probability", type=float, default=0.9, metavar="P", help=helped)


def _check_ensemble_options(args, scn, path):
    """Refuse (exit 2) an ensemble the scenario cannot sample, or a probability outside [0, 1]."""
    if not 0.0 <= args.min_success_probability <= 1.0:
        raise BadInput(f"--min-success-probability must lie in [0, 1], got {args.min_success_probability}")
    if args.ensemble is None:
        return
    if args.ensemble < 1:
        raise BadInput(f"--ensemble must be at least 1, got {args.ensemble}")
    if scn.uncertainty is None:
        raise BadInput(
            f"{path}: --ensemble needs an [uncertainty] table naming what is uncertain "
            "(see planning/uncertainty.py or the README), and the scenario has none"
        )


def _cache_option(p):
    p.add_argument(
        "--no-cache",
        action="store_true",
        help="do not keep compiled programs on disk (default: kept in $PHYSPLAN_CACHE_DIR or ~/.cache/physplan/jax)",
    )


def cmd_cache(args):
    from mass_net.memory import format_bytes
    from planning import cache

    if args.action == "clear":
        gone = cache.clear()
        print(f"removed {gone['entries']} compiled programs ({format_bytes(gone['bytes'])}) from {gone['folder']}")
    else:
        now = cache.info()
        print(f"{now['folder']}: {now['entries']} compiled programs, {format_bytes(now['bytes'])}")
    return EXIT_OK


def build_parser():
    parser = argparse.ArgumentParser(
        prog="physplan",
        description="Predict what a vehicle really does when it executes a plan (Jimenez, Luciani & Laugier 1993).",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    ev = sub.add_parser("evaluate", help="roll out target placements and judge them")
    ev.add_argument("scenario", nargs="?", help=f"scenario TOML (default: the embedded {DEFAULT_SCENARIO})")
    _placement_options(ev)
    ev.add_argument("--out", metavar="FILE", help="results JSON, rewritten atomically after every chunk")
    ev.add_argument("--csv", metavar="FILE", help="one row per plan")
    ev.add_argument("--trajectories", metavar="FILE", help="recorded vehicle positions (.npz)")
    ev.add_argument("--record-every", type=float, metavar="S", help="seconds between recorded frames (default 0.1)")
    ev.add_argument("--resume", action="store_true", help="continue an interrupted run from --out")
    _ensemble_options(
        ev,
        "run every plan in N worlds sampled from the scenario's [uncertainty] table; "
        "--batch-size then counts rollouts (plans x N)",
        "a plan succeeds when it passes in at least this share of the worlds",
    )
    ev.add_argument("--quiet", action="store_true", help="no progress bar")
    add_memory_option(ev)
    ev.set_defaults(func=cmd_evaluate)
    ck = sub.add_parser("check", help="validate a scenario and describe its world")
    ck.add_argument("scenario")
    add_memory_option(ck)
    ck.set_defaults(func=cmd_check)
    tn = sub.add_parser("tune", help="tune the target placements until the vehicle passes")
    tn.add_argument("scenario", nargs="?", help=f"scenario TOML (default: the embedded {DEFAULT_SCENARIO})")
    tn.add_argument("--method", choices=["adam", "cem", "random", "hybrid"], help="default: the scenario's [tune]")
    tn.add_argument("--starts", type=int, metavar="N", help="placements optimised together")
    tn.add_argument("--iters", type=int, metavar="K", help="iterations")
    tn.add_argument("--seed", type=int, metavar="S", help="seed of the starts and of the sampling methods")
    tn.add_argument("--initial", metavar="FILE", help="start from the first placement of this file")
    tn.add_argument("--out", metavar="FILE", help="the scenario with the tuned targets.placements (TOML)")
    tn.add_argument("--report", metavar="FILE", help="JSON report: budget, best placement and metrics, history")
    tn.add_argument("--plot", metavar="FILE", help="convergence plot (PNG): loss and success rate against rollouts")
    tn.add_argument(
        "--until-success",
        action="store_true",
        help="stop at the first iterate the exact laws judge a success (with --ensemble: whose success "
        "probability reaches --min-success-probability) instead of running every iteration",
    )
    _ensemble_options(
        tn,
        "robust tuning: the mean objective over N worlds sampled from the scenario's [uncertainty] table, "
        "iterates judged by their success probability",
        "the success probability an iterate needs to succeed",
    )
    tn.add_argument("--quiet", action="store_true", help="no progress bar")
    add_memory_option(tn)
    tn.set_defaults(func=cmd_tune)
    rd = sub.add_parser("render", help="draw the world and its rollouts (PNG, GIF or MP4)")
    rd.add_argument("scenario", nargs="?")
    _placement_options(rd)
    rd.add_argument("--out", required=True, metavar="FILE", help=".png, .pdf, .svg, .gif or .mp4")
    rd.add_argument("--record-every", type=float, default=0.1, metavar="S", help="seconds between frames")
    add_memory_option(rd)
    rd.set_defaults(func=cmd_render)
    ca = sub.add_parser("cache", help="the folder of compiled programs: info or clear")
    ca.add_argument("action", choices=["info", "clear"])
    ca.set_defaults(func=cmd_cache, no_cache=True)
    from planning import haptics_cli

    haptics_cli.add_parser(sub)
    for name, command in sub.choices.items():
        if name != "cache":
            _cache_option(command)
    return parser


def main(argv=None) -> int:
    from mass_net import parallel

    parallel.use_host_cores()
    args = build_parser().parse_args(argv)
    if not getattr(args, "no_cache", False):
        from planning import cache

        cache.enable()
    try:
        return args.func(args)
    except BadInput as err:
        print(f"physplan: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("physplan: interrupted; results written so far are kept (continue with --resume)", file=sys.stderr)
        return 130
    except Exception as err:
        if os.environ.get("PHYSPLAN_DEBUG"):
            raise
        print(
            f"physplan: internal error: {type(err).__name__}: {err}\n"
            "(a bug in physplan; rerun with PHYSPLAN_DEBUG=1 for the traceback)",
            file=sys.stderr,
        )
        return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())
