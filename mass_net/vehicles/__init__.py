"""Vehicles Phi(M), built from parameters: never hand-written arrays.

Rigid parts are almost indeformable springs; articulations are spring/damper
structures (paper, section 3.2 and Fig. 2b). Each builder adds its masses and
links to a :class:`~mass_net.network.NetworkBuilder` and returns a
:class:`Vehicle` that names its reference point, its contact (wheel) masses,
the masses a physical target pulls, and its chassis frame (for tilt).

Masses with a radius are the vehicle's hull balls, its shape for what a world
puts around it (a plan's channel borders and obstacles): the wheels and, for
rover6, rigid6 and tracked, balls on the body (and rover6's hitch). Only
``Vehicle.wheels`` touch the terrain.

Local frame of every vehicle: x forward, y left, z up; ``start`` places the
local origin (on the ground, under the vehicle's centre) and ``heading``
rotates it about z.

* :func:`train`: the planar train of experiment 6.2 (2-D), in :mod:`.planar_train`.
* :func:`rover6`: the articulated six-wheel rover of experiment 6.3 (3-D), and
  :func:`rigid6`, the same rover with its joints locked, in :mod:`.articulated_rover`.
* :func:`tracked`: a tracked vehicle, each track a loop of balls around grooved
  wheels (3-D), in :mod:`.tracked_vehicle`.
* :func:`rim_wheel`: a wheel made of a ring of balls on spokes, which rolls
  through contact friction (2-D or 3-D), in :mod:`.spoked_wheel`.
* :func:`build`: any of the first four by name (:mod:`.kinds`).
* :class:`Vehicle` and :func:`part_name` (:mod:`.vehicle`); the frame
  measurements :func:`reference_point`, :func:`frame_axes`, :func:`tilt_deg`
  (:mod:`.frame`).
"""

from mass_net.vehicles.articulated_rover import Rover6Spec, rigid6, rover6
from mass_net.vehicles.frame import frame_axes, reference_point, tilt_deg
from mass_net.vehicles.kinds import KINDS, build
from mass_net.vehicles.planar_train import TrainSpec, train
from mass_net.vehicles.spoked_wheel import RimWheelSpec, rim_wheel
from mass_net.vehicles.tracked_vehicle import TrackedSpec, tracked
from mass_net.vehicles.vehicle import Vehicle, part_name

__all__ = [
    "KINDS",
    "RimWheelSpec",
    "Rover6Spec",
    "TrackedSpec",
    "TrainSpec",
    "Vehicle",
    "build",
    "frame_axes",
    "part_name",
    "reference_point",
    "rigid6",
    "rim_wheel",
    "rover6",
    "tilt_deg",
    "tracked",
    "train",
]
