"""Gradient-based target placement: the vehicle through the channel, found automatically.

The paper found the placement that gets the train through the corridor after
a few attempts by an operator. Here a batch of placements (multi-start) is
moved by gradient (optax) on a differentiable objective of the placements:

    J(p) = w_progress (sum_i (1 - q_i) + d / L)              progress to the subgoals
         + w_channel  mean_t h(excursion + safety)^2         the channel's safety margin
         + w_obstacle mean_t h(safety - clearance)^2         the real obstacles' safety distance
         + w_tilt     mean_t 2 (1 - cos tilt)                (3-D)
         + w_time     mean_t (1 - q_last)                    time to goal, as a fraction of the duration
         + w_effort   |p - g|^2 / L^2                        placements far from their subgoals

where ``q`` is the soft target-switching progress at the end of the rollout,
``d`` the distance from the vehicle to the subgoals still ahead (weighted by
the switching mixture), ``L`` the length of the subgoal path and ``h`` a soft
hinge (:meth:`planning.metrics.Monitor._costs`). The rollout uses the smooth
laws and the soft switching, with ``jax.checkpoint`` around every sample of
steps so a gradient's memory grows with the number of samples, not steps.
Every iterate is also judged with the exact laws (:class:`~planning.evaluate.Evaluator`):
success is what the exact laws say.

Robust tuning (``ensemble=N``): the objective is the mean of ``J`` over ``N``
worlds sampled from the scenario's ``[uncertainty]`` table
(:mod:`planning.ensemble`), the same ``N`` worlds throughout the run (common
random numbers), and every iterate is judged by its success probability over
them (exact laws); an iterate succeeds when that probability reaches
``min_success_probability``, and the best iterate is the one of highest
probability (then lowest loss). A rollout in the budget is one plan in one
sampled world.

Methods, with the same budget accounting (one rollout = one plan simulated
once, smooth or exact; a gradient counts as one smooth rollout):

* ``adam``: multi-start gradient descent, per-start gradient clipping; an
  iterate whose loss or gradient is not finite, or whose gradient norm
  exceeds ``1e6``, is rejected (the start keeps its placement) and counted;
* ``random``: random search around the initial placement;
* ``cem``: the cross-entropy method (a Gaussian refit to the best 20 %);
* ``hybrid``: CEM for the first third of the iterations (to find the basin
  where the gradient is flat, e.g. a vehicle stuck behind an obstacle), then
  adam from the best placements found.
"""

from __future__ import annotations

import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from mass_net import parallel, vectors
from mass_net.files import atomic_target
from planning import targets as targets_lib
from planning.ensemble import Ensemble
from planning.evaluate import Evaluator, rollout_plans
from planning.metrics import mean_rows
from planning.scenario import schema
from planning.world import build_world

__all__ = ["METHODS", "Objective", "TuneResult", "tune"]

METHODS = schema.METHODS  # the scenario format's [tune] methods: one list
_MAX_GRAD_NORM = 1e6


@dataclasses.dataclass
class TuneResult:
    """What a tuning run found, with its budget and its history."""

    method: str
    starts: int
    iters: int  # iterations run (fewer than asked when stopped at the first success)
    rollouts: int
    wall_s: float
    compile_s: float
    success: bool
    best_placement: list
    best_metrics: dict
    history: list
    rejected: int = 0
    first_success_rollouts: int | None = None
    first_success_wall_s: float | None = None

    def report(self) -> dict:
        return dataclasses.asdict(self)


class Objective:
    """The differentiable objective of a scenario's placements, and its exact-law judge.

    Args:
      scenario: the :class:`~planning.scenario.Scenario` (its ``[tune]`` weights).
      batch: placements per call (static).
      checkpoint: rematerialise each sample of steps in the gradient.
      ensemble: ``None`` (the nominal world) or the number of worlds sampled from the
        scenario's ``[uncertainty]`` table; the loss of a placement is then its mean over them.
      ensemble_seed: the seed of those worlds.
      min_success_probability: with an ensemble, the probability an iterate needs to succeed.
      memory_budget: of both worlds (:func:`~planning.world.build_world`).
    """

    def __init__(
        self,
        scenario,
        batch,
        *,
        checkpoint=True,
        ensemble=None,
        ensemble_seed=0,
        min_success_probability=0.9,
        memory_budget=None,
    ):
        self.scenario = scenario
        self.batch = int(batch)
        self.world = build_world(scenario, smooth=True, memory_budget=memory_budget)
        # the exact world is built beside the smooth one: under the same budget, less what that holds
        exact_world = build_world(scenario, memory_budget=self.world.memory_budget)
        self.ensemble = self.exact_ensemble = None
        self.n_worlds = 1
        if ensemble is not None:
            self.ensemble = Ensemble.sample(self.world, ensemble, ensemble_seed)
            self.exact_ensemble = Ensemble.sample(exact_world, ensemble, ensemble_seed)
            self.n_worlds = self.ensemble.n
        self.exact = Evaluator(
            exact_world,
            batch_size=self.batch * self.n_worlds,
            ensemble=self.exact_ensemble,
            min_success_probability=min_success_probability,
        )
        sim = scenario.sim
        self.n_samples = max(1, sim.steps // sim.sample_steps)
        self.checkpoint = bool(checkpoint)
        goals = np.array([g.position for g in self.world.scenario.subgoals])  # in the world's frame
        start_ref = np.mean(self.world.start[self.world.vehicle.reference, :2], axis=0)
        path = np.concatenate([start_ref[None], goals])
        self.path_length = float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1))) or 1.0
        self.goals = goals
        w = scenario.tune
        self.weights = dict(
            progress=w.w_progress,
            channel=w.w_channel,
            obstacle=w.w_obstacle,
            tilt=w.w_tilt,
            time=w.w_time,
            effort=w.w_effort,
        )
        self.compile_s = 0.0
        self._value_and_grad = jax.jit(jax.value_and_grad(self._total, has_aux=True))
        self._value = jax.jit(self.losses)

    # -- traceable ------------------------------------------------------------------------------
    def losses(self, placements, params=None):
        """Loss per plan ``(batch,)`` of placements ``(batch, n_subgoals, 2)``, one block of rollouts per device.

        ``params``: the smooth world's :class:`~planning.world.WorldParams` (arguments of the compiled
        program, not its constants; default: the world's own). With an ensemble, each plan's mean loss
        over the sampled worlds.
        """
        params = self.world.parameters() if params is None else params
        if self.ensemble is None:
            return parallel.over_batch(self._block_losses, in_axes=(None, 0))(params, placements)
        n = self.n_worlds
        rollouts = jnp.repeat(placements, n, axis=0)  # plan p in sample k at p n + k
        inputs = self.ensemble.rollout_inputs(np.tile(np.arange(n), placements.shape[0]), self.world.dtype)
        per_rollout = parallel.over_batch(self._block_losses, in_axes=(None, 0, 0, 0, None))(params, rollouts, *inputs)
        return jnp.mean(jnp.reshape(per_rollout, (placements.shape[0], n)), axis=1)

    def _block_losses(self, params, placements, start=None, variation=None, heights=None):
        world = self.world.bind(params)
        dtype = world.dtype
        if start is None:
            start = jnp.broadcast_to(jnp.asarray(world.start, dtype), (placements.shape[0], *world.start.shape))
        grid = None if self.ensemble is None else self.ensemble.relief_grid
        carry, acc, _ = rollout_plans(
            world,
            start,
            placements,
            n_samples=self.n_samples,
            checkpoint=self.checkpoint,
            variation=variation,
            heights=heights,
            relief_grid=grid,
        )
        q = acc["q"]
        weights = targets_lib.mixture(q)
        ref = mean_rows(carry.position, world.vehicle.reference)
        ahead = 0.0
        for i, (gx, gy) in enumerate(self.goals.tolist()):
            d2 = (ref[0] - gx) ** 2 + (ref[1] - gy) ** 2
            ahead = ahead + weights[i] * vectors.safe_sqrt(d2)
        n = self.n_samples
        w = self.weights
        progress = jnp.sum(1.0 - q, axis=0) + ahead / self.path_length
        effort = jnp.sum((placements - jnp.asarray(self.goals, dtype)) ** 2, axis=(1, 2)) / self.path_length**2
        loss = (
            w["progress"] * progress
            + w["channel"] * acc["cost_channel"] / n
            + w["obstacle"] * acc["cost_obstacle"] / n
            + w["tilt"] * acc["cost_tilt"] / n
            + w["time"] * acc["cost_time"] / n
            + w["effort"] * effort
        )
        return loss

    def _total(self, placements, params):
        losses = self.losses(placements, params)
        return jnp.sum(jnp.where(jnp.isfinite(losses), losses, 0.0)), losses

    # -- host -----------------------------------------------------------------------------------
    def _inputs(self, placements):
        """Placements in the file's frame to the world's (:mod:`planning.frame`), on the devices."""
        pl = jnp.asarray(np.asarray(placements, np.float64) - self.world.origin[:2], self.world.dtype)
        return parallel.shard_batch(pl, self.batch)

    def value_and_grad(self, placements):
        """``(losses (batch,), gradients (batch, n_subgoals, 2))`` as numpy arrays."""
        t0 = time.perf_counter()
        (_, losses), grads = self._value_and_grad(self._inputs(placements), self.world.parameters())
        losses, grads = np.asarray(losses, np.float64), np.asarray(grads, np.float64)
        if not self.compile_s:
            self.compile_s = time.perf_counter() - t0
        return losses, grads

    def value(self, placements):
        """Losses ``(batch,)`` (forward only)."""
        return np.asarray(self._value(self._inputs(placements), self.world.parameters()), np.float64)

    def judge(self, placements):
        """Exact-law metrics of every placement (a list of dicts)."""
        metrics, _ = self.exact.chunk(placements)
        return metrics


def _clip_rows(grads, clip):
    """Scale each start's gradient to a norm of at most ``clip``; also return the norms."""
    norms = np.sqrt(np.sum(grads**2, axis=(1, 2)))
    if clip > 0:
        scale = np.minimum(1.0, clip / np.maximum(norms, 1e-30))
        grads = grads * scale[:, None, None]
    return grads, norms


class _Tracker:
    """Budget, best iterate, first success and the history of a run."""

    def __init__(self, objective, progress, stop_on_success=False):
        self.objective = objective
        self.stop_on_success = bool(stop_on_success)
        self.done = False
        self.rollouts = 0
        self.best = None  # (not success, -success probability, loss, placement, metrics)
        self.history = []
        self.first_success = None
        self.t0 = time.perf_counter()
        self.progress = progress

    def judge(self, placements):
        """Exact-law metrics of ``placements``, counted in the budget (one rollout per plan and sampled world)."""
        self.rollouts += len(placements) * self.objective.n_worlds
        return self.objective.judge(placements)

    def record(self, it, placements, losses, extra_rollouts, metrics=None):
        """Book an iterate: its losses (``nan`` where not computed) and its exact-law metrics (judged if not given)."""
        if metrics is None:
            metrics = self.judge(placements)
        self.rollouts += extra_rollouts * self.objective.n_worlds
        ok = np.array([m["success"] for m in metrics])
        chance = np.array([m.get("success_probability", float(m["success"])) for m in metrics])
        finite = np.where(np.isfinite(losses), losses, np.inf)
        for k in range(len(placements)):
            key = (not ok[k], -float(chance[k]), float(finite[k]))  # a success, then the likeliest, then the loss
            if self.best is None or key < self.best[:3]:
                self.best = (*key, np.array(placements[k]), metrics[k])
        if ok.any() and self.first_success is None:
            self.first_success = (self.rollouts, time.perf_counter() - self.t0)
        self.done = self.stop_on_success and self.first_success is not None
        entry = {
            "iter": it,
            "loss": float(np.min(finite)) if np.isfinite(finite).any() else None,
            "mean_loss": float(np.mean(finite[np.isfinite(finite)])) if np.isfinite(finite).any() else None,
            "success_rate": float(ok.mean()),
            "best_success_probability": -self.best[1],
            "rollouts": self.rollouts,
            "best_loss": self.best[2],
            "best_placement": self.best[3].tolist(),
        }
        self.history.append(entry)
        if self.progress is not None:
            self.progress(entry)
        return metrics


def _initial(scenario, starts, spread, rng, initial=None):
    base = scenario.placements if initial is None else np.asarray(initial, np.float64)
    out = base[None] + spread * rng.standard_normal((starts, *base.shape))
    out[0] = base
    return out


def _adam(objective, tracker, placements, iters, lr, clip, first_iter=0):
    """Multi-start adam. Each iterate is judged before its gradient is taken, so a run that stops at its
    first success does not pay for a gradient it will not use."""
    opt = optax.adam(lr)
    state = opt.init(jnp.asarray(placements))
    rejected = 0
    for it in range(first_iter, first_iter + iters):
        metrics = tracker.judge(placements)
        if tracker.stop_on_success and any(m["success"] for m in metrics):
            tracker.record(it, placements, np.full(len(placements), np.nan), 0, metrics)
            break
        losses, grads = objective.value_and_grad(placements)  # one program for every iterate, the last too
        tracker.record(it, placements, losses, len(placements), metrics)
        grads, norms = _clip_rows(grads, clip)
        bad = ~np.isfinite(losses) | ~np.all(np.isfinite(grads), axis=(1, 2)) | (norms > _MAX_GRAD_NORM)
        rejected += int(bad.sum())
        if it == first_iter + iters - 1:
            break
        grads = np.where(bad[:, None, None], 0.0, grads)
        updates, state = opt.update(jnp.asarray(grads), state)
        proposal = np.asarray(optax.apply_updates(jnp.asarray(placements), updates), np.float64)
        placements = np.where(bad[:, None, None], placements, proposal)
    return placements, rejected


def _cem(objective, tracker, mean, std, iters, rng, elite_fraction=0.2, first_iter=0):
    pop = objective.batch
    n_elite = max(2, int(round(elite_fraction * pop)))
    elites = None
    for it in range(first_iter, first_iter + iters):
        samples = mean[None] + std[None] * rng.standard_normal((pop, *mean.shape))
        if it == first_iter:
            samples[0] = mean
        losses = objective.value(samples)
        metrics = tracker.record(it, samples, losses, extra_rollouts=pop)
        ok = np.array([m["success"] for m in metrics])
        if tracker.done:
            elites = samples[np.argsort(~ok, kind="stable")[:n_elite]]
            break
        order = np.lexsort((np.where(np.isfinite(losses), losses, np.inf), ~ok))
        elites = samples[order[:n_elite]]
        mean = elites.mean(axis=0)
        std = np.maximum(elites.std(axis=0), 0.02)
    return mean, std, elites


def tune(
    scenario,
    *,
    method=None,
    starts=None,
    iters=None,
    seed=None,
    initial=None,
    progress=None,
    stop_on_success=False,
    ensemble=None,
    ensemble_seed=0,
    min_success_probability=0.9,
    memory_budget=None,
) -> TuneResult:
    """Tune the target placements of ``scenario``.

    Args:
      scenario: the :class:`~planning.scenario.Scenario`; its ``[tune]`` table gives the defaults.
      method: ``adam``, ``random``, ``cem`` or ``hybrid``.
      starts: placements optimised together (the population of cem and random).
      iters: iterations.
      seed: of the starting spread and of the sampling methods.
      initial: ``(n_subgoals, 2)`` where to start (default: the scenario's placements).
      progress: ``progress(entry)`` after every iteration (``entry``: a history dict).
      stop_on_success: stop at the first iterate that the exact laws judge a success (with an
        ensemble: whose success probability reaches ``min_success_probability``).
      ensemble: tune over this many worlds sampled from the ``[uncertainty]`` table (robust tuning), or ``None``.
      ensemble_seed: the seed of those worlds (the same worlds for the whole run).
      min_success_probability: with an ensemble, the probability an iterate needs to count as a success.
      memory_budget: a :class:`~mass_net.memory.Budget`, bytes, or ``None``
        (half this machine's memory) for the worlds (their terrain and contact tables).
    """
    cfg = scenario.tune
    method = method or cfg.method
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; methods: {', '.join(METHODS)}")
    starts = int(starts or cfg.starts)
    iters = int(iters or cfg.iters)
    seed = cfg.seed if seed is None else int(seed)
    if starts < 1 or iters < 1:
        raise ValueError(f"starts and iters must be positive, got {starts} and {iters}")
    rng = np.random.default_rng(seed)
    robust = dict(ensemble=ensemble, ensemble_seed=ensemble_seed, min_success_probability=min_success_probability)
    objective = Objective(scenario, starts, memory_budget=memory_budget, **robust)
    tracker = _Tracker(objective, progress, stop_on_success)
    base = scenario.placements if initial is None else np.asarray(initial, np.float64)
    rejected = 0
    if method == "adam":
        _, rejected = _adam(
            objective, tracker, _initial(scenario, starts, cfg.spread, rng, base), iters, cfg.learning_rate, cfg.clip
        )
    elif method == "random":
        for it in range(iters):
            samples = (
                _initial(scenario, starts, cfg.spread, rng, base)
                if it == 0
                else (base[None] + cfg.spread * rng.standard_normal((starts, *base.shape)))
            )
            tracker.record(it, samples, objective.value(samples), extra_rollouts=starts)
            if tracker.done:
                break
    elif method == "cem":
        _cem(objective, tracker, base.copy(), np.full(base.shape, cfg.spread), iters, rng)
    else:  # hybrid
        n_cem = max(1, iters // 3)
        mean, std, elites = _cem(objective, tracker, base.copy(), np.full(base.shape, cfg.spread), n_cem, rng)
        seeds = np.concatenate([elites, mean[None] + std[None] * rng.standard_normal((starts, *base.shape))])[:starts]
        seeds[0] = tracker.best[3]
        if iters - n_cem > 0 and not tracker.done:
            _, rejected = _adam(objective, tracker, seeds, iters - n_cem, cfg.learning_rate, cfg.clip, first_iter=n_cem)
    wall = time.perf_counter() - tracker.t0
    best = tracker.best
    first = tracker.first_success
    return TuneResult(
        method=method,
        starts=starts,
        iters=len(tracker.history),
        rollouts=tracker.rollouts,
        wall_s=wall,
        compile_s=objective.compile_s + (objective.exact.compile_s or 0.0),
        success=not best[0],
        best_placement=best[3].tolist(),
        best_metrics=best[4],
        history=tracker.history,
        rejected=rejected,
        first_success_rollouts=None if first is None else first[0],
        first_success_wall_s=None if first is None else first[1],
    )


def plot_history(results, out):
    """Loss and exact-law success rate against rollouts, one line per result (method); written atomically."""
    from pathlib import Path

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    out = Path(out)
    fig = Figure(figsize=(9, 3.6), layout="constrained")
    FigureCanvasAgg(fig)
    ax_loss, ax_ok = fig.subplots(1, 2)
    for res in results:
        rollouts = [h["rollouts"] for h in res.history]
        ax_loss.plot(rollouts, [h["best_loss"] for h in res.history], label=res.method)
        ax_ok.plot(rollouts, [h["success_rate"] for h in res.history], label=res.method)
    ax_loss.set(xlabel="rollouts", ylabel="best loss so far", yscale="log")
    ax_ok.set(xlabel="rollouts", ylabel="success rate of the iterate (exact laws)", ylim=(-0.02, 1.02))
    for ax in (ax_loss, ax_ok):
        ax.grid(alpha=0.3)
        ax.legend()
    with atomic_target(out) as tmp:
        fig.savefig(tmp, dpi=110)
    return out
