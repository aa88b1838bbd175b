"""planning: scenarios, generalized obstacles, physical targets, metrics, batch evaluation and tuning.

A plan SP = (C, g1 ... gn) (a safe channel and subgoals) becomes a world
(:func:`planning.world.build_world`): the vehicle's network, the terrain's
balls, the channel's borders and the real obstacles as generalized obstacles,
and one physical target per subgoal. :class:`planning.evaluate.Evaluator`
rolls out thousands of target placements at once and
:mod:`planning.metrics` judges them; :mod:`planning.tune` moves the placements
by gradient (or CEM, random search) until the vehicle passes;
:mod:`planning.teleop` lets a (simulated) operator drive a target through
the force-feedback device (:mod:`haptics`);
:mod:`planning.render` draws worlds and rollouts, :mod:`planning.replay` shows
them in 3-D in a browser; ``physplan``
(:mod:`planning.cli`) is the command line.
"""

from planning import evaluate, metrics, obstacles, scenario, targets, world
from planning.evaluate import Evaluator
from planning.scenario import Scenario, ScenarioError, load
from planning.world import World, WorldError, build_world

__all__ = [
    "Evaluator",
    "Scenario",
    "ScenarioError",
    "World",
    "WorldError",
    "build_world",
    "evaluate",
    "load",
    "metrics",
    "obstacles",
    "scenario",
    "targets",
    "world",
]
