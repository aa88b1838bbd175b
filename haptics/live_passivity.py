"""Passivity enforced in the loop: Hannaford and Ryu's (2002) passivity observer and passivity controller.

The observer watches the port between the device and the virtual
environment (the renderer: a wall, or the coupling and the world behind
it), where the controller sees what crosses it: the handle's motion, read as
``v(n) = (y(n) - y(n-1)) / T``, and the force commands ``f`` the renderer
returns (forces on the handle, so ``-f`` acts on the environment). A force
computed at sample ``n`` acts over the period after ``n + d`` (``d`` the
device's computation delay), so the observer pairs the motion of each
period with the command that acted during it, and credits the device's own
viscous damping ``b/r^2`` (dissipated in the device, as the sampled-wall
bound ``b/r^2 > K (T/2 + t_d)`` counts it):

    E(n) = sum_k [ -T f(k - 1 - d) . v(k) + T (b/r^2) |v(k)|^2 ],

non-negative while the rendering is passive. (Paired with the force of the
same sample, a sampled spring looks passive however stiff; without the
credit, every spring looks active.) When ``E``, with the dissipation already
commanded but not yet acting, is negative, the controller is a variable
damper on the handle, ``f <- f - alpha(n) v(n)`` with ``alpha(n) = -E / (T
|v(n)|^2)``, commanding the dissipation of the whole excess; otherwise
``alpha = 0`` and the renderer is untouched (a passive rendering is not
damped at all). A step with the handle at rest (``|v|`` under
``rest_speed``) can dissipate nothing; the damper's force is bounded by the
device's peak force. Measured on the 2-D stick with a wall probed at 20 Hz
(``tests/test_haptics_live.py``): the observer stays non-negative up to the
bound and turns negative at 1.2 times it; at 2 and 3 times the bound the
uncontrolled hand gets back 6 and 20 mJ more than it put in, while with the
controller the hand's port stays at or above 0 J.

:class:`PassivityController` wraps any renderer (the interface of
:func:`haptics.coupling.cosimulate`), so the live loop and the offline
co-simulation run the same controller, traceable and differentiable; its
``info`` adds ``observer_energy`` (J), ``pc_damping`` (N*s/m) and
``pc_dissipated`` (J commanded so far).
"""

from __future__ import annotations

import jax.numpy as jnp

__all__ = ["PassivityController"]


class PassivityController:
    """A renderer with the passivity observer and the variable damper of Hannaford and Ryu (see the module docstring).

    Args:
      inner: the renderer (``init(device, dtype)``, ``render(state, reading, velocity)``).
      device: the :class:`~haptics.device.Device` (its period and its computation delay pair forces with motion).
      enabled: ``False`` keeps the observer and never damps (to see the uncontrolled loop).
      gain: the share of the excess the damper takes each step (1; 0 damps nothing); data, so one compiled
        run may serve controlled and uncontrolled loops alike.
      max_force: bound on the damper's force per DOF (N); default the device's peak force at the handle.
      rest_speed: handle speeds below it (m/s) count as rest.
    """

    def __init__(self, inner, device, *, enabled: bool = True, gain=1.0, max_force=None, rest_speed: float = 1e-9):
        self.inner = inner
        self.period = float(device.period)
        self.delay = int(device.delay)
        self.enabled = bool(enabled)
        self.gain = gain
        self.max_force = float(min(device.peak_force())) if max_force is None else float(max_force)
        self.rest_speed = float(rest_speed)
        self.device_damping = tuple(float(b) for b in device.handle_damping())

    def init(self, device, dtype):
        zero = jnp.zeros((), dtype)
        n = self.delay + 1
        held = jnp.zeros((n, device.n_modules), dtype)  # the last commands, oldest first
        return (self.inner.init(device, dtype), (zero, zero, held, jnp.zeros(n, dtype)))

    def control(self, pc_state, force, velocity, xp=jnp):
        """One sample of the observer and the damper: ``(pc_state, command, (energy, alpha, dissipated))``.

        ``pc_state`` is the second half of :meth:`init`'s state; ``force`` the renderer's command, ``velocity``
        the handle's backward difference. ``xp`` is the array module: ``jax.numpy`` in a traced renderer,
        ``numpy`` in the live device loop (:mod:`haptics.live`), the same arithmetic in the same dtype.
        """
        energy, dissipated, held, pending = pc_state
        T = self.period
        # the period that just ended ran under the command of `delay` samples before it
        b_d = xp.asarray(self.device_damping, velocity.dtype)
        energy = energy - T * xp.sum(held[0] * velocity) + T * xp.sum(b_d * velocity * velocity)
        pending = pending[1:]  # that command's damping is now in the observed energy
        expected = energy + xp.sum(pending)
        v2 = xp.sum(velocity * velocity)
        moving = v2 > self.rest_speed**2
        alpha = xp.where(moving & (expected < 0), -expected / (T * xp.where(moving, v2, 1.0)), 0.0)
        alpha = (alpha * self.gain if self.enabled else xp.zeros_like(alpha)).astype(velocity.dtype)
        damper = xp.clip(-alpha * velocity, -self.max_force, self.max_force)
        spent = -T * xp.sum(damper * velocity)  # >= 0: what the damper is to take out of the handle
        command = force + damper
        held = xp.concatenate([held[1:], command[None]], axis=0)
        pending = xp.concatenate([pending, xp.reshape(spent, (1,))])
        dissipated = dissipated + spent
        return (energy, dissipated, held, pending), command, (energy, alpha, dissipated)

    def render(self, state, reading, velocity):
        inner_state, pc_state = state
        inner_state, force, info = self.inner.render(inner_state, reading, velocity)
        pc_state, command, (energy, alpha, dissipated) = self.control(pc_state, force, velocity)
        info = dict(info, observer_energy=energy, pc_damping=alpha, pc_dissipated=dissipated)
        return (inner_state, pc_state), command, info
