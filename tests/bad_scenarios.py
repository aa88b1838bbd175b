"""Scenario files, good and bad, shared by the scenario and CLI tests.

``GOOD_2D`` (a train in a corridor) and ``GOOD_3D`` (a rover6 on generated
hills) are valid and self-contained. ``BAD`` lists ``(case_name, toml_text,
expected)``: one mistake per file, each text complete on its own; loading it
raises :class:`planning.scenario.ScenarioError` with a problem whose key
contains ``expected`` (for whole-file problems, key ``""``, whose message
contains it). No case needs a file to exist: the files some of them name
(``missing.obj``, ``missing.npy``, ...) are intentionally absent, so those
cases may also report the missing file next to their own mistake.

``BAD_WORLDS`` lists files of the same form that load, but whose world cannot
be built: :func:`planning.world.build_world` raises a
:class:`planning.world.WorldError` whose key is ``expected`` (``physplan
check`` exits 2 naming it). Most were found by ``tests/test_fuzz_check.py``.
"""

GOOD_2D = """\
schema = 1
name = "corridor-train"
dim = 2

[sim]
dt = 0.001
duration = 20.0

[vehicle]
kind = "train"
start = [0.0, 0.0]
heading = 0.0

[channel]
centerline = [[0.0, 0.0], [10.0, 0.0], [14.0, 4.0]]
half_width = 1.2
safety_distance = 0.2

[[obstacles]]
center = [5.0, 0.3]
radius = 0.5

[[subgoals]]
position = [10.0, 0.0]
tolerance = 0.6

[[subgoals]]
position = [14.0, 4.0]

[targets]
stiffness = 40.0
max_force = 120.0

[tune]
method = "adam"
starts = 8
iters = 20
"""

GOOD_3D = """\
schema = 1
name = "hills-rover"
dim = 3

[sim]
dt = 0.001
duration = 10.0
settle = 0.5

[vehicle]
kind = "rover6"
start = [-6.0, 0.0]

[terrain]
source = "hills"
size = [16.0, 8.0]
height = 0.3
seed = 2

[channel]
centerline = [[-6.0, 0.0], [6.0, 0.0]]
half_width = 1.5

[[subgoals]]
position = [6.0, 0.0]
"""


def _edit(text, old, new):
    """``text`` with the one occurrence of ``old`` replaced by ``new``."""
    assert text.count(old) == 1, f"{old!r} occurs {text.count(old)} times"
    return text.replace(old, new)


_2D, _3D = GOOD_2D, GOOD_3D
_SIM_2D = "[sim]\ndt = 0.001\nduration = 20.0\n"
_TERRAIN_3D = '[terrain]\nsource = "hills"\nsize = [16.0, 8.0]\nheight = 0.3\nseed = 2\n'

# GOOD_3D on plastic soil, its [soil] table open for one more key
_PLASTIC = _edit(_3D, "seed = 2\n", 'seed = 2\nsoil = "plastic"\n') + "\n[soil]\n"

BAD = [
    ("missing_schema", _edit(_2D, "schema = 1\n", ""), "schema"),
    ("schema_2", _edit(_2D, "schema = 1", "schema = 2"), "schema"),
    ("schema_string", _edit(_2D, "schema = 1", 'schema = "1"'), "schema"),
    ("empty_name", _edit(_2D, 'name = "corridor-train"', 'name = ""'), "name"),
    ("dim_4", _edit(_2D, "dim = 2", "dim = 4"), "dim"),
    ("unknown_top_level_key", _edit(_2D, "dim = 2\n", "dim = 2\nnmae = 'x'\n"), "nmae"),
    ("misspelled_key", _edit(_2D, "half_width = 1.2", "half_widht = 1.2"), "channel.half_widht"),
    ("string_for_number", _edit(_2D, "half_width = 1.2", 'half_width = "1.2"'), "channel.half_width"),
    ("bool_for_number", _edit(_2D, "dt = 0.001", "dt = true"), "sim.dt"),
    ("float_for_integer", _edit(_2D, "starts = 8", "starts = 8.5"), "tune.starts"),
    ("negative_half_width", _edit(_2D, "half_width = 1.2", "half_width = -1.2"), "channel.half_width"),
    ("nan_dt", _edit(_2D, "dt = 0.001", "dt = nan"), "sim.dt"),
    ("dt_not_below_duration", _edit(_2D, _SIM_2D, "[sim]\ndt = 30.0\nduration = 20.0\n"), "sim.dt"),
    ("too_many_steps", _edit(_2D, _SIM_2D, "[sim]\ndt = 1e-6\nduration = 20.0\n"), "sim.duration"),
    ("too_many_settle_steps", _edit(_3D, "settle = 0.5", "settle = 1e30"), "sim.settle"),
    ("zero_sample_every", _edit(_2D, "duration = 20.0\n", "duration = 20.0\nsample_every = 0\n"), "sim.sample_every"),
    ("unknown_precision", _edit(_2D, "duration = 20.0\n", 'duration = 20.0\nprecision = "float16"\n'), "sim.precision"),
    (
        "string_native_contact",
        _edit(_2D, "duration = 20.0\n", 'duration = 20.0\nnative_contact = "yes"\n'),
        "sim.native_contact",
    ),
    ("placements_count", _edit(_2D, "max_force = 120.0\n", "placements = [[10.0, 0.5]]\n"), "targets.placements"),
    ("terrain_in_2d", _edit(_2D, "[channel]", _TERRAIN_3D + "\n[channel]"), "terrain"),
    ("rover6_in_2d", _edit(_2D, 'kind = "train"', 'kind = "rover6"'), "vehicle.kind"),
    ("train_in_3d", _edit(_3D, 'kind = "rover6"', 'kind = "train"'), "vehicle.kind"),
    ("3d_without_terrain", _edit(_3D, _TERRAIN_3D, ""), "terrain"),
    ("unknown_vehicle_kind", _edit(_3D, 'kind = "rover6"', 'kind = "rover8"'), "vehicle.kind"),
    ("unknown_terrain_source", _edit(_3D, 'source = "hills"', 'source = "lunar"'), "terrain.source"),
    ("mesh_without_file", _edit(_3D, 'source = "hills"', 'source = "mesh"'), "terrain.file"),
    ("missing_file", _edit(_3D, 'source = "hills"', 'source = "mesh"\nfile = "missing.obj"'), "terrain.file"),
    (
        "mesh_meshing_direct",
        _edit(_3D, 'source = "hills"', 'source = "mesh"\nfile = "missing.obj"\nmeshing = "direct"'),
        "terrain.meshing",
    ),
    (
        "heightfield_npy_without_spacing",
        _edit(_3D, 'source = "hills"', 'source = "heightfield"\nfile = "missing.npy"'),
        "terrain.spacing",
    ),
    (
        "heightfield_wrong_suffix",
        _edit(_3D, 'source = "hills"', 'source = "heightfield"\nfile = "site.png"'),
        "terrain.file",
    ),
    (
        "rock_radius_min_above_max",
        _edit(_3D, "seed = 2\n", "seed = 2\nrock_radius = [0.5, 0.2]\n"),
        "terrain.rock_radius",
    ),
    ("start_outside_channel", _edit(_2D, "start = [0.0, 0.0]", "start = [5.0, 3.0]"), "vehicle.start"),
    ("subgoal_outside_channel", _edit(_2D, "position = [14.0, 4.0]", "position = [14.0, 8.0]"), "subgoals[1].position"),
    (
        "centerline_one_point",
        _edit(_2D, "centerline = [[0.0, 0.0], [10.0, 0.0], [14.0, 4.0]]", "centerline = [[0.0, 0.0]]"),
        "channel.centerline",
    ),
    (
        "repeated_centerline_point",
        _edit(_2D, "[[0.0, 0.0], [10.0, 0.0], [14.0, 4.0]]", "[[0.0, 0.0], [0.0, 0.0], [14.0, 4.0]]"),
        "channel.centerline[1]",
    ),
    ("vector_of_3_numbers", _edit(_2D, "center = [5.0, 0.3]", "center = [5.0, 0.3, 0.0]"), "obstacles[0].center"),
    ("negative_obstacle_radius", _edit(_2D, "radius = 0.5", "radius = -0.5"), "obstacles[0].radius"),
    ("missing_vehicle_start", _edit(_2D, "start = [0.0, 0.0]\n", ""), "vehicle.start"),
    ("tip_over_above_180", _edit(_2D, "heading = 0.0", "tip_over_deg = 200.0"), "vehicle.tip_over_deg"),
    ("unknown_vehicle_param", _edit(_2D, "heading = 0.0", "n_cart = 3"), "vehicle.n_cart"),
    ("float_vehicle_count", _edit(_2D, "heading = 0.0", "n_carts = 2.5"), "vehicle.n_carts"),
    ("huge_vehicle_count", _edit(_2D, "heading = 0.0", "n_carts = 4611686018427387904"), "vehicle.n_carts"),
    ("zero_vehicle_mass", _edit(_3D, 'kind = "rover6"', 'kind = "rover6"\nwheel_mass = 0.0'), "vehicle.wheel_mass"),
    ("zero_vehicle_slip_velocity", _edit(_2D, "heading = 0.0", "slip_velocity = 0"), "vehicle.slip_velocity"),
    ("rigid6_locked", _edit(_3D, 'kind = "rover6"', 'kind = "rigid6"\nlocked = false'), "vehicle.locked"),
    ("unknown_drive", _edit(_3D, 'kind = "rover6"', 'kind = "rover6"\ndrive = "legs"'), "vehicle.drive"),
    ("train_driven", _edit(_2D, "heading = 0.0", 'drive = "wheels"'), "vehicle.drive"),
    (
        "string_motor_reaction",
        _edit(_3D, 'kind = "rover6"', 'kind = "rover6"\nmotor_reaction = "yes"'),
        "vehicle.motor_reaction",
    ),
    (
        "zero_max_wheel_torque",
        _edit(_3D, 'kind = "rover6"', 'kind = "rover6"\nmax_wheel_torque = 0.0'),
        "vehicle.max_wheel_torque",
    ),
    (
        "string_max_wheel_speed",
        _edit(_3D, 'kind = "rover6"', 'kind = "rover6"\nmax_wheel_speed = "fast"'),
        "vehicle.max_wheel_speed",
    ),
    (
        "negative_wheel_inertia",
        _edit(_3D, 'kind = "rover6"', 'kind = "rover6"\nwheel_inertia = -0.1'),
        "vehicle.wheel_inertia",
    ),
    ("ramp_too_steep", _edit(_3D, 'source = "hills"', 'source = "ramp"\nslope = 1.6'), "terrain.slope"),
    ("negative_ramp_slope", _edit(_3D, 'source = "hills"', 'source = "ramp"\nslope = -0.1'), "terrain.slope"),
    ("unknown_soil", _edit(_3D, "seed = 2\n", 'seed = 2\nsoil = "sand"\n'), "terrain.soil"),
    ("soil_table_on_rigid_terrain", _3D + '\n[soil]\npreset = "clay"\n', "soil"),
    ("unknown_soil_preset", _PLASTIC + 'preset = "mud"\n', "soil.preset"),
    ("misspelled_soil_key", _PLASTIC + "kc = 1.0\n", "soil.kc"),
    ("negative_soil_k_c", _PLASTIC + "k_c = -1.0\n", "soil.k_c"),
    ("string_soil_k_phi", _PLASTIC + 'k_phi = "stiff"\n', "soil.k_phi"),
    ("zero_soil_moduli", _PLASTIC + "k_c = 0.0\nk_phi = 0.0\n", "soil.k_phi"),
    ("zero_soil_n", _PLASTIC + "n = 0.0\n", "soil.n"),
    ("negative_soil_cohesion", _PLASTIC + "cohesion = -5.0\n", "soil.cohesion"),
    ("soil_friction_angle_90", _PLASTIC + "friction_angle = 90.0\n", "soil.friction_angle"),
    ("zero_soil_shear_modulus", _PLASTIC + "shear_modulus = 0.0\n", "soil.shear_modulus"),
    ("negative_soil_elastic_modulus", _PLASTIC + "elastic_modulus = -4e7\n", "soil.elastic_modulus"),
    ("nan_soil_damping", _PLASTIC + "damping = nan\n", "soil.damping"),
    ("zero_soil_max_sinkage", _PLASTIC + "max_sinkage = 0.0\n", "soil.max_sinkage"),
    ("soil_in_2d", _2D + '\n[soil]\npreset = "clay"\n', "soil"),
    (
        "negative_wheel_width",
        _edit(_3D, 'kind = "rover6"', 'kind = "rover6"\nwheel_width = -0.2'),
        "vehicle.wheel_width",
    ),
    ("unknown_table", _edit(_2D, "[sim]", "[simulation]"), "simulation"),
    ("vehicle_array_of_tables", _edit(_2D, "[vehicle]", "[[vehicle]]"), "vehicle"),
    ("obstacles_as_table", _edit(_2D, "[[obstacles]]", "[obstacles]"), "obstacles"),
    ("no_subgoals", _edit(_3D, "[[subgoals]]\nposition = [6.0, 0.0]\n", ""), "subgoals"),
    ("zero_subgoal_tolerance", _edit(_2D, "tolerance = 0.6", "tolerance = 0.0"), "subgoals[0].tolerance"),
    ("unknown_tune_method", _edit(_2D, 'method = "adam"', 'method = "sgd"'), "tune.method"),
    ("toml_syntax_error", _edit(_2D, "dim = 2", "dim = "), "line 3"),
]

_CENTERLINE_2D = "centerline = [[0.0, 0.0], [10.0, 0.0], [14.0, 4.0]]"
# GOOD_2D's train starts with its rear carts behind the channel's first point (the start check refuses
# it when the world is built); these cases need a world that gets past the start, to fail further on
_2D_BUILT = _edit(_2D, _CENTERLINE_2D, "centerline = [[-6.0, 0.0], [10.0, 0.0], [14.0, 4.0]]")

BAD_WORLDS = [
    (
        "channel_too_long_for_its_border_balls",
        _edit(_2D_BUILT, "[14.0, 4.0]]", "[14.0, 4.0], [1e30, 4.0]]"),
        "channel",
    ),
    ("channel_too_wide_for_its_border_balls", _edit(_2D_BUILT, "half_width = 1.2", "half_width = 1e30"), "channel"),
    # a huge obstacle or safety distance swallows the start: the start check names it first
    ("obstacle_too_large_for_the_start", _edit(_2D_BUILT, "radius = 0.5", "radius = 1e30"), "vehicle.start"),
    (
        "safety_distance_too_large_for_the_start",
        _edit(_2D_BUILT, "safety_distance = 0.2", "safety_distance = 1e30"),
        "vehicle.start",
    ),
    # a wheel's spin too light for the time step: the spin's stability check (mass_net.stability.check_spin)
    (
        "driven_wheel_inertia_too_small_for_dt",
        _edit(_3D, 'kind = "rover6"', 'kind = "rover6"\ndrive = "wheels"\nwheel_inertia = 1e-4'),
        "sim.dt",
    ),
    # a wheel of no width on plastic soil: Bekker's k_c / b
    (
        "zero_wheel_width_on_soil",
        _edit(_PLASTIC, 'kind = "rover6"', 'kind = "rover6"\nwheel_width = 0.0'),
        "vehicle.wheel_width",
    ),
    (
        "tracked_groove_wider_than_its_wheels",
        _edit(_3D, 'kind = "rover6"', 'kind = "tracked"\ngroove = 1.0'),
        "vehicle",
    ),
]
