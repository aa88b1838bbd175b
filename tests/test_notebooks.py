"""The research notebooks: committed without outputs, and every code cell runs at reduced sizes.

Each notebook's code cells are executed in order in one namespace, with
``PHYSPLAN_NOTEBOOK_SMALL=1`` (the notebooks shrink their grids, samples and
simulated times), ``MPLBACKEND=Agg`` and the working folder ``notebooks/``, as
Jupyter would run them; IPython magics and shell lines (``%``, ``!``) are
skipped. Then the namespace is checked for the experiment's results.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

NOTEBOOKS = Path(__file__).resolve().parent.parent / "notebooks"
NAMES = ("01_corridor.ipynb", "02_hills_rover.ipynb", "03_target_tuning.ipynb", "04_haptics.ipynb")


def code_cells(name):
    """``(index, cell, source)`` of each code cell of a notebook."""
    nb = json.loads((NOTEBOOKS / name).read_text(encoding="utf-8"))
    assert nb["nbformat"] == 4
    out = []
    for i, c in enumerate(nb["cells"]):
        if c["cell_type"] == "code":
            src = c["source"] if isinstance(c["source"], str) else "".join(c["source"])
            out.append((i, c, src))
    return out


def run_notebook(name, monkeypatch):
    """Execute a notebook's code cells in one namespace, as a kernel started in ``notebooks/`` would."""
    import matplotlib

    monkeypatch.setenv("PHYSPLAN_NOTEBOOK_SMALL", "1")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.chdir(NOTEBOOKS)
    matplotlib.use("Agg")  # pyplot may already be imported with another backend
    import matplotlib.pyplot as plt

    ns = {"__name__": "__main__"}
    try:
        for i, _, src in code_cells(name):
            lines = [line for line in src.splitlines() if not line.lstrip().startswith(("%", "!"))]
            exec(compile("\n".join(lines), f"{name}[{i}]", "exec"), ns)
    finally:
        plt.close("all")
    return ns


@pytest.mark.parametrize("name", NAMES)
def test_notebook_is_committed_without_outputs(name):
    cells = code_cells(name)
    assert cells, f"{name} has no code cells"
    for i, c, _ in cells:
        assert c.get("outputs") == [], f"{name}: code cell {i} has outputs"
        assert c.get("execution_count") is None, f"{name}: code cell {i} has an execution count"


@pytest.mark.filterwarnings("ignore:FigureCanvasAgg is non-interactive")
def test_corridor_notebook_passes_with_the_scenario_placements_and_jams_on_the_subgoals(monkeypatch):
    ns = run_notebook("01_corridor.ipynb", monkeypatch)
    assert ns["SMALL"] is True
    assert len(ns["grid_metrics"]) == ns["GRID"] ** 2
    assert ns["success"].shape == (ns["GRID"], ns["GRID"])
    prob = ns["prob"]  # the success-probability map over the same grid, from the [uncertainty] table
    assert prob.shape == ns["success"].shape and np.all((prob >= 0) & (prob <= 1))
    assert all(m["n_samples"] == ns["ENSEMBLE"] for m in ns["ens_metrics"])
    assert ns["m_pass"]["success"], ns["m_pass"]["failure"]
    assert ns["m_pass"]["time_to_goal"] < ns["s"].sim.duration
    assert not ns["m_fail"]["success"]
    assert ns["m_fail"]["failure"].startswith("stopped short")
    assert ns["rec"].positions.shape[:2] == (2, len(ns["rec"].time))


@pytest.mark.filterwarnings("ignore:FigureCanvasAgg is non-interactive")
def test_hills_rover_notebook_compares_articulated_and_rigid_rovers(monkeypatch):
    ns = run_notebook("02_hills_rover.ipynb", monkeypatch)
    n = len(ns["chosen"])
    assert n == ns["N_SHOW"]
    for kind in ("rover6", "rigid6"):
        fraction = ns["contact_fraction"][kind]
        assert fraction.shape == (n,)
        assert np.all((fraction >= 0.0) & (fraction <= 1.0)), fraction
        assert np.all(np.isfinite(ns["max_tilt"][kind]))
        contact = ns["contact"][kind]
        assert contact.shape == (n, len(ns["records"][kind].time), 6)
        assert contact.any(), f"{kind}: no wheel ever touches the terrain"
    # the notebook's geometric contacts (overlap with a terrain ball) bound the metric's from above:
    # the metric counts a wheel only while its normal force k delta - z w is positive, and a wheel
    # rising out of an overlap bears none
    own = ns["contact"]["rover6"].all(axis=2).mean(axis=1)
    assert np.all(own >= ns["contact_fraction"]["rover6"] - 0.02)
    np.testing.assert_allclose(own, ns["contact_fraction"]["rover6"], atol=0.2)


def test_target_tuning_notebook_compares_methods_from_a_failing_start(monkeypatch):
    ns = run_notebook("03_target_tuning.ipynb", monkeypatch)
    assert not ns["failing"]["success"]  # the targets on the subgoals jam the train
    results = ns["results"]
    assert set(results) == {"adam", "cem", "random"}
    for r in results.values():
        assert r.rollouts == 2 * ns["STARTS"] * len(r.history)  # objective rollouts + exact judgements
    # the tuned plan drawn is the one the exact laws judged again
    assert ns["tuned"]["success"] == ns["best"].success


@pytest.mark.filterwarnings("ignore:FigureCanvasAgg is non-interactive")
def test_haptics_notebook_shows_bandwidth_z_width_and_a_passive_teleoperated_corridor(monkeypatch):
    ns = run_notebook("04_haptics.ipynb", monkeypatch)
    assert ns["SMALL"] is True
    # force response: the paper's 700-800 Hz, and the sampled plant at 44.1 kHz matches the closed form
    assert 700 <= ns["bw"] <= 800
    assert np.all(ns["mag_err"] < 0.02), ns["mag_err"]
    assert np.all(np.isfinite(ns["H_slow"])) and len(ns["H_slow"]) == len(ns["SLOW_F"])
    # Z-width: the null wall (K = B = 0) is passive, the stiffest one without virtual damping is not
    passive = ns["passive"]
    assert passive.shape == (ns["ZW_K"], ns["ZW_B"])
    assert passive[0, 0]
    assert not passive[-1, 0]
    # the energy observer: a wall inside the analytic bound never gives energy back, one outside does
    assert ns["E_inside_min"] >= -1e-6
    assert ns["E_outside_min"] < -1e-3
    # the teleoperated run reaches the goal, the hand feels the target, and the coupling stays passive
    result = ns["result"]
    assert result.metrics["success"], result.metrics["failure"]
    assert result.metrics["time_to_goal"] < ns["s"].sim.duration
    assert np.abs(result.trace["felt_force"]).max() > 0.01
    assert result.trace["energy"].min() >= -1e-6
    assert ns["reached"] is not None
    # aiming into the inner corner jams the train, and the hand then feels the saturated pull
    jam = ns["jam"]
    assert not jam.metrics["success"]
    assert jam.metrics["failure"].startswith("stopped short")
    assert ns["jam_contact_late"] > 0.9
    np.testing.assert_allclose(ns["felt_jam"][ns["late"]].mean(), ns["saturated"], rtol=0.02)
    for run in (jam, ns["bad"]):
        assert run.trace["energy"].min() >= -1e-6
    # tuning improves transparency and keeps the gains inside the passivity bound
    tuned = ns["tuned"]
    assert tuned["final"] < tuned["initial"]
    assert tuned["margin"] > 0
    assert len(tuned["history"]) == ns["TUNE_ITERS"]
