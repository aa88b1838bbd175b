"""The tune objective's programs are keyed by every constant of their trace (their export: test_tune.py)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from planning import cache, scenario
from planning.tune import Objective

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def _short(**sim):
    scn = scenario.load(EXAMPLES / "corridor_train.toml")
    return dataclasses.replace(scn, sim=dataclasses.replace(scn.sim, duration=0.2, **sim))


def _key(obj, kind="value_and_grad", width=None):
    return obj.trace_key(kind, obj.arguments(np.zeros((obj.batch, 2, 2)), width=width))


def test_the_program_key_names_every_constant_of_the_trace():
    base = Objective(_short(), 2)
    key = _key(base)
    scn = base.scenario
    tune, targets = scn.tune, scn.targets
    variants = {
        "weight": dataclasses.replace(scn, tune=dataclasses.replace(tune, w_progress=tune.w_progress * 2)),
        "goal": dataclasses.replace(
            scn, subgoals=(dataclasses.replace(scn.subgoals[0], position=(5.0, 0.5)), *scn.subgoals[1:])
        ),
        "samples": _short(sample_every=scn.sim.sample_steps // 2),
        "switching width": dataclasses.replace(
            scn, targets=dataclasses.replace(targets, switching_width=targets.switching_width * 2)
        ),
    }
    keys = {"base": key}
    for name, variant in variants.items():
        keys[name] = _key(Objective(variant, 2))
    keys["batch"] = _key(Objective(scn, 4))
    keys["checkpoint"] = _key(Objective(scn, 2, checkpoint=False))
    keys["forward"] = _key(base, "value")
    keys["ensemble"] = _key(Objective(scn, 2, ensemble=2))
    keys["ensemble seed"] = _key(Objective(scn, 2, ensemble=2, ensemble_seed=1))
    assert len(set(keys.values())) == len(keys), keys.keys()
    assert _key(Objective(scn, 2)) == key  # an objective alike shares the program
    assert _key(base, width=0.1) == key  # the width is an input: one program for every width
    # mechanical: any attribute enters the key, one it cannot name is refused
    base.path_length += 1e-6
    assert _key(base) != key
    base.extra = lambda x: x
    with pytest.raises(TypeError, match="cannot name"):
        _key(base)
    assert cache.key_text({"b": np.float32(1), "a": (1, None)}) == cache.key_text({"a": (1, None), "b": np.float32(1)})
    assert cache.key_text(np.zeros(2, np.float32)) != cache.key_text(np.zeros(2, np.float64))
