"""The research notebooks: committed without outputs, and run by a real Jupyter kernel at reduced sizes.

Each notebook is executed with nbclient in a fresh ``python3`` kernel (this
environment's python; jupyter_client puts ``sys.executable`` in the kernel
spec's ``python``), started in ``notebooks/`` with this checkout first on
``PYTHONPATH`` and ``PHYSPLAN_NOTEBOOK_SMALL=1`` (a ``SMALL`` flag at the top of
each notebook shrinks grids, samples and simulated times). The kernel gets
neither the suite's ``XLA_FLAGS`` nor a matplotlib backend: the notebook
chooses its JAX devices and Jupyter its inline backend, as for a user.

The checks read what each notebook's last cell saves (JSON, in the folder
``PHYSPLAN_NOTEBOOK_RESULTS``), and count the figures: a cell the test puts
before the notebook's own counts every figure pyplot makes, one after it
reports the count, and each of them must be among the executed notebook's
``image/png`` outputs (a library that switched the backend, as
``matplotlib.use("Agg")`` did, would leave them all undrawn).
"""

from __future__ import annotations

import importlib.util
import json
import os
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
NOTEBOOKS = ROOT / "notebooks"
NAMES = (
    "01_corridor.ipynb",
    "02_hills_rover.ipynb",
    "03_target_tuning.ipynb",
    "04_haptics.ipynb",
    "05_plan_from_map.ipynb",
    "06_soft_ground.ipynb",
)
CELL_TIMEOUT_S = 600  # s, for one cell: generous, the test machine may be shared

# Counts the figures pyplot makes: plt.subplots, plt.subplot_mosaic and the libraries' plots all go through
# plt.figure. Imports no JAX, so the notebook's first cell still runs before JAX starts.
COUNT_FIGURES = """\
import matplotlib.pyplot as _plt

_physplan_figures = []
_physplan_plt_figure = _plt.figure


def _physplan_counting_figure(*args, **kwargs):
    fig = _physplan_plt_figure(*args, **kwargs)
    if all(fig is not seen for seen in _physplan_figures):
        _physplan_figures.append(fig)
    return fig


_plt.figure = _physplan_counting_figure
"""
REPORT = """\
import json as _json
import sys as _sys

import planning as _planning

print(_json.dumps({"figures": len(_physplan_figures), "python": _sys.executable, "planning": _planning.__file__}))
"""


def run_notebook(name, tmp_path):
    """Execute notebook ``name`` in a fresh kernel; ``(results it saved, executed cells, kernel report)``."""
    # imported here, not at collection: nbformat's jsonschema builds its format grammars on import (2.3 CPU s
    # that every pytest process collecting this module paid, running notebooks or not)
    import nbclient  # the [notebooks] extra, which [test] pulls in
    import nbformat

    nb = nbformat.read(NOTEBOOKS / name, as_version=4)
    nb.cells = [nbformat.v4.new_code_cell(COUNT_FIGURES), *nb.cells, nbformat.v4.new_code_cell(REPORT)]
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "MPLBACKEND")}
    env["PHYSPLAN_NOTEBOOK_SMALL"] = "1"
    env["PHYSPLAN_NOTEBOOK_RESULTS"] = str(tmp_path)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])
    client = nbclient.NotebookClient(
        nb, timeout=CELL_TIMEOUT_S, kernel_name="python3", resources={"metadata": {"path": str(NOTEBOOKS)}}
    )
    client.execute(env=env)
    report = json.loads(nb.cells[-1].outputs[-1]["text"].strip().splitlines()[-1])
    results = json.loads((tmp_path / name.replace(".ipynb", ".json")).read_text(encoding="utf-8"))
    return results, nb.cells[1:-1], report


def check_kernel_and_figures(cells, report):
    """The kernel ran this python and this checkout, and every figure it made is an image among the outputs."""
    assert Path(report["python"]).resolve() == Path(sys.executable).resolve()
    assert Path(report["planning"]).resolve().is_relative_to(ROOT)
    images = sum("image/png" in out.get("data", {}) for cell in cells for out in cell.get("outputs", []))
    assert report["figures"] > 0
    assert images == report["figures"], f"{report['figures']} figures drawn, {images} shown"


@pytest.mark.parametrize("name", NAMES)
def test_notebook_is_committed_without_outputs(name):
    nb = json.loads((NOTEBOOKS / name).read_text(encoding="utf-8"))
    assert nb["nbformat"] == 4
    cells = [(i, c) for i, c in enumerate(nb["cells"]) if c["cell_type"] == "code"]
    assert cells, f"{name} has no code cells"
    for i, c in cells:
        assert c.get("outputs") == [], f"{name}: code cell {i} has outputs"
        assert c.get("execution_count") is None, f"{name}: code cell {i} has an execution count"


def test_every_committed_notebook_is_checked():
    assert sorted(p.name for p in NOTEBOOKS.glob("*.ipynb")) == sorted(NAMES)


def test_corridor_notebook_passes_with_the_scenario_placements_and_jams_on_the_subgoals(tmp_path):
    r, cells, report = run_notebook("01_corridor.ipynb", tmp_path)
    check_kernel_and_figures(cells, report)
    assert r["small"] is True
    grid = r["grid"]
    assert r["n_grid_metrics"] == grid**2
    assert np.shape(r["success"]) == (grid, grid)
    prob = np.asarray(r["prob"])  # the success-probability map over the same grid, from the [uncertainty] table
    assert prob.shape == (grid, grid) and np.all((prob >= 0) & (prob <= 1))
    assert all(n == r["ensemble"] for n in r["ensemble_samples"])
    assert r["passing"]["success"], r["passing"]["failure"]
    assert r["passing"]["time_to_goal"] < r["duration"]
    assert not r["failing"]["success"]
    assert r["failing"]["failure"].startswith("stopped short")
    assert r["record_shape"][:2] == [2, r["n_records"]]


def test_hills_rover_notebook_compares_articulated_and_rigid_rovers(tmp_path):
    r, cells, report = run_notebook("02_hills_rover.ipynb", tmp_path)
    check_kernel_and_figures(cells, report)
    n = len(r["chosen"])
    assert n == r["n_show"]
    for kind in ("rover6", "rigid6"):
        fraction = np.asarray(r["contact_time_fraction"][kind])
        assert fraction.shape == (n,)
        assert np.all((fraction >= 0.0) & (fraction <= 1.0)), fraction
        assert np.all(
            (np.asarray(r["contact_fraction"][kind]) >= 0.0) & (np.asarray(r["contact_fraction"][kind]) <= 1.0)
        )
        assert np.all(np.isfinite(r["max_tilt"][kind]))
        contact = np.asarray(r["contact"][kind], bool)
        n_records = len(r["record_times"][kind])
        assert contact.shape == (n, n_records, 6)
        assert contact.any(), f"{kind}: no wheel ever touches the terrain"
        check_geometric_contact_bounds_the_metric(
            contact, fraction, np.asarray(r["record_times"][kind]), r["contact_relaxation_time"]
        )
    # the paper's 6.3 claim, over equal distances from the same start on the same terrain: the articulated
    # rover keeps all six wheels down over more of the way than the rigid one (measured at this size: 0.38
    # against 0.02 over the first ~2.1 m, each of the 4 placements; at full size 0.26 against 0.12 over
    # ~3.4 m, while over time the jammed rigid6 scores 0.73 against 0.52), and so does the metric over the
    # whole distance each travelled
    over = {k: np.asarray(r["contact_over_equal_distance"][k]) for k in ("rover6", "rigid6")}
    assert over["rover6"].mean() > over["rigid6"].mean(), over
    metric = {k: np.mean(r["contact_fraction"][k]) for k in ("rover6", "rigid6")}
    assert metric["rover6"] > metric["rigid6"], metric
    if importlib.util.find_spec("viser") is None:  # the [replay] extra: the notebook says it skipped the replay
        assert r["replay"] is None
    else:  # the replay cell wrote the kept plans of the articulated rover, and showed the folder in the page
        folder = Path(r["replay"])
        assert (folder / "index.html").is_file() and (folder / "replay.viser").stat().st_size > 0
        assert len(json.loads((folder / "plans.json").read_text())["plans"]) == n
        html = [out for cell in cells for out in cell.get("outputs", []) if "text/html" in out.get("data", {})]
        assert any("__VISER_EMBED_DATA__" in "".join(out["data"]["text/html"]) for out in html)


def check_geometric_contact_bounds_the_metric(contact, fraction, times, relaxation_time):
    """The notebook's geometric contacts against the metric's ``all_wheels_contact_time_fraction``, sample by sample.

    ``contact``: ``(n_plans, n_samples, n_wheels)`` bool, each wheel's hub within reach of a terrain ball;
    ``fraction``: ``(n_plans,)`` the metric's fraction of samples with every wheel's normal force
    ``k delta - z w`` positive; ``times``: ``(n_samples,)`` (s); ``relaxation_time``: ``z / k`` (s).

    The records are every sample, so the metric's fraction is a whole number of the recorded frames, and
    every frame it counts has all wheels overlapping: the geometric count bounds it from below, exactly.
    A frame the geometry counts and the metric does not has a wheel that overlaps (``delta > 0``) but
    bears no force: it rises out at ``w >= k delta / z``, and at that speed its overlap closes within
    ``z / k`` (4 ms on these hills), shorter than a sample, so it no longer overlaps at the next frame (or
    the record ends there). Those frames bound the difference from above.
    """
    interval = np.diff(times)
    np.testing.assert_allclose(interval, interval[0], rtol=1e-6)  # one frame per sample
    assert relaxation_time < interval[0], (relaxation_time, interval[0])
    n_frames = contact.shape[1]
    metric_frames = fraction * n_frames
    np.testing.assert_allclose(metric_frames, np.round(metric_frames), atol=1e-9)
    metric_frames = np.round(metric_frames).astype(int)
    all_down = contact.all(axis=2)  # (n_plans, n_frames)
    one_leaves = np.ones_like(all_down)  # after the last frame nothing is known
    one_leaves[:, :-1] = ~contact[:, 1:].all(axis=2)
    geometric = all_down.sum(axis=1)
    assert np.all(geometric >= metric_frames), (geometric, metric_frames)
    assert np.all(geometric - metric_frames <= (all_down & one_leaves).sum(axis=1)), (
        geometric,
        metric_frames,
        (all_down & one_leaves).sum(axis=1),
    )


def test_target_tuning_notebook_compares_methods_from_a_failing_start(tmp_path):
    r, cells, report = run_notebook("03_target_tuning.ipynb", tmp_path)
    check_kernel_and_figures(cells, report)
    assert not r["failing"]["success"]  # the targets on the subgoals jam the train
    methods = r["methods"]
    assert set(methods) == {"adam", "cem", "random"}
    for m in methods.values():  # an objective rollout and an exact judgement per start and iterate
        assert m["rollouts"] == 2 * m["starts"] * m["iterations"]
    # the tuned plan drawn is the one the exact laws judged again
    assert r["tuned_success"] == r["best_success"]
    # the start solved step by step is a run of the notebook's; the suite's committed runs are summarized
    # and drawn per method, and the diagnostics (on the runs' objective) are finite
    assert r["shown"] in methods and r["shown_iterates"] == methods[r["shown"]]["iterations"]
    assert r["suite_runs"] > 0 and {"adam", "cem"} <= set(r["suite_methods"])
    assert sum(line["runs"] for line in r["suite_summary"]) == r["suite_runs"]
    assert all(0.0 <= line["solved_fraction"] <= 1.0 for line in r["suite_summary"])
    for row in r["diagnostics"]:
        assert all(np.isfinite(c) and -1.0 <= c <= 1.0 for c in row["cosines"]), row
        assert all(s is not None and np.isfinite(s) for s in row["snr"]), row


def test_haptics_notebook_shows_bandwidth_z_width_and_a_passive_teleoperated_corridor(tmp_path):
    r, cells, report = run_notebook("04_haptics.ipynb", tmp_path)
    check_kernel_and_figures(cells, report)
    assert r["small"] is True
    # force response: the paper's 700-800 Hz, and the sampled plant at 44.1 kHz matches the closed form
    assert 700 <= r["bandwidth"] <= 800
    assert np.all(np.asarray(r["magnitude_error"]) < 0.02), r["magnitude_error"]
    assert r["slow_response_finite"] and r["n_slow_response"] == len(r["slow_frequencies"])
    # Z-width: the null wall (K = B = 0) is passive, the stiffest one without virtual damping is not
    passive = np.asarray(r["passive"], bool)
    assert passive.shape == tuple(r["z_width_grid"])
    assert passive[0, 0]
    assert not passive[-1, 0]
    # the energy observer: a wall inside the analytic bound never gives energy back, one outside does
    assert r["energy_inside_min"] >= -1e-6
    assert r["energy_outside_min"] < -1e-3
    # the teleoperated run reaches the goal, the hand feels the target, and the coupling stays passive
    run = r["teleop"]
    assert run["success"], run["failure"]
    assert run["time_to_goal"] < r["duration"]
    assert run["max_abs_felt_force"] > 0.01
    assert run["min_energy"] >= -1e-6
    assert r["reached"] is not None
    # aiming into the inner corner jams the train, and the hand then feels the saturated pull
    jam = r["jam"]
    assert not jam["success"]
    assert jam["failure"].startswith("stopped short")
    assert r["jam_contact_late"] > 0.9
    np.testing.assert_allclose(r["felt_jam_late_mean"], r["saturated"], rtol=0.02)
    for run in (jam, r["bad"]):
        assert run["min_energy"] >= -1e-6
    # tuning improves transparency and keeps the gains inside the passivity bound
    tuned = r["tuning"]
    assert tuned["final"] < tuned["initial"]
    assert tuned["margin"] > 0
    assert tuned["iterations"] == r["tune_iters"]


def test_soft_ground_notebook_sinks_shears_and_leaves_ruts(tmp_path):
    """Notebook 06 at its small sizes: the plate's sinkage within 10 % of Bekker's at every load (as
    tests/test_soil.py), the dragged plate's traction at Janosi-Hanamoto's limit within 5 % (the drag is
    shorter than the unit test's), the plan on sand sinking and on rigid ground not, and ruts left."""
    r, cells, report = run_notebook("06_soft_ground.ipynb", tmp_path)
    check_kernel_and_figures(cells, report)
    for name, sunk in r["plate_sinkage"].items():
        np.testing.assert_allclose(sunk, r["plate_bekker"][name], rtol=0.10)
    assert r["traction_end"] == pytest.approx(r["shear_limit"], rel=0.05)
    pull = np.asarray(r["drawbar_pull_at_slip"]["pull"])
    assert np.all(np.diff(pull) > 0)  # Janosi-Hanamoto's thrust grows with the slip
    assert r["plan"]["rigid"]["max_sinkage"] is None and r["plan"]["sand"]["max_sinkage"] > 0.005
    assert r["ruts_balls"] > 0 and 0.005 < r["ruts_max"] < 0.1


def test_plan_from_map_notebook_plans_through_the_pass_and_judges_the_plan(tmp_path):
    r, cells, report = run_notebook("05_plan_from_map.ipynb", tmp_path)
    check_kernel_and_figures(cells, report)
    assert r["small"] is True
    assert 0.0 < r["blocked_fraction"] < 1.0  # the ridge's flanks are blocked, the pass and the plain are not
    # examples/make_dem.py: the ridge along x = 15 m is open only in its pass, about y = 20 m (17..23 at its rim)
    assert r["path_crossing_y"] and all(17.0 < y < 23.0 for y in r["path_crossing_y"])
    # the path keeps the rover's clearance up to a cell (motions are checked every half cell)
    assert r["min_path_clearance"] >= r["clearance_needed"] - r["resolution"]
    assert r["n_subgoals"] >= 2
    # the written plan, its targets leading the subgoals, passes the exact physics; with the targets on the
    # subgoals the rover stalls short of the first one (their pull fades as it nears), and goes to repair
    assert r["first_success"]
    assert not r["naive_success"] and r["naive_failure"].startswith("stopped short")
    assert r["repaired_what"] == "naive"
    assert r["steps"] and r["steps"][0]["action"] == "evaluate"
