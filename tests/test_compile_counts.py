"""Compile counts: equal worlds share one program; per-rollout parameters never recompile."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from planning import evaluate, scenario
from planning.ensemble import Ensemble
from planning.evaluate import Evaluator
from planning.world import build_world

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


@pytest.fixture
def traces(monkeypatch):
    """How many times the rollout was traced (each new compiled program traces it once)."""
    count = {"n": 0}
    real = evaluate.rollout_plans

    def counting(*args, **kwargs):
        count["n"] += 1
        return real(*args, **kwargs)

    monkeypatch.setattr(evaluate, "rollout_plans", counting)
    evaluate._PROGRAMS.clear()
    return count


def _corridor(duration=0.3, **targets):
    scn = scenario.load(EXAMPLES / "corridor_train.toml")
    scn = dataclasses.replace(scn, sim=dataclasses.replace(scn.sim, duration=duration))
    if targets:
        scn = dataclasses.replace(scn, targets=dataclasses.replace(scn.targets, **targets))
    return scn


def test_equal_worlds_compile_once_and_other_worlds_compile_again(traces):
    a, b = build_world(_corridor()), build_world(_corridor())
    assert a is not b and a == b and hash(a) == hash(b)
    first, _ = Evaluator(a, batch_size=4).chunk(_corridor().placements[None])
    assert traces["n"] == 1
    again, _ = Evaluator(b, batch_size=3).chunk(_corridor().placements[None])  # 3 and 4 plans: the same 16 lanes
    assert traces["n"] == 1 and again == first
    other = build_world(_corridor(stiffness=90.0))
    assert other != a
    Evaluator(other, batch_size=4).chunk(_corridor().placements[None])
    assert traces["n"] == 2


def test_parameters_that_vary_per_rollout_do_not_recompile(traces):
    world = build_world(_corridor())
    plans = _corridor().placements[None] + np.array([[[0.0, 0.0], [0.0, 0.0]], [[0.3, 0.1], [0.0, 0.2]]])
    verdicts = []
    for seed in (0, 1, 2):  # other sampled worlds: other masses, starts, target stiffnesses
        ens = Ensemble.sample(world, 4, seed=seed)
        verdicts.append(Evaluator(world, batch_size=8, ensemble=ens).chunk(plans)[0])
    assert traces["n"] == 1
    assert verdicts[0] != verdicts[1]  # the samples really differ
