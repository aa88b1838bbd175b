"""The virtual coupling split at the device port: the device loop renders it, the world behind lags ``lag`` samples.

In a live run (:mod:`haptics.live`) the world is computed in compiled blocks
by a process of its own, so the device loop cannot wait for the world's step
of the sample it is rendering. The coupling force of
:class:`~haptics.coupling.Teleoperation` is linear in the handle's image
(``p_d = offset + scale * y``, ``v_d = scale * v``) and in the proxy's state::

    F_c(k) = mean over the world steps of [k_c (p_d(k) - p) + b_c (v_d(k) - v)]
           = k_c p_d(k) + b_c v_d(k) - a(k),   a(k) = mean of (k_c p + b_c v),

so it splits into a part of the handle, rendered at once, and the world's
*anchor* ``a`` (N). The world, stepped with the readings it received, applies
``F_c(k)`` on the target exactly as the synchronous co-simulation does and
publishes ``a(k)``; the device loop renders at sample ``k``

    f(k) = -force_scale (k_c p_d(k) + b_c v_d(k) - a(k - lag)),

with the anchor of ``lag`` samples before (the anchor of the world's initial
state before sample ``lag``). So the handle's spring is undelayed, and only
the proxy's motion reaches the hand ``lag`` samples late. :class:`SplitCoupling`
is that renderer for the offline co-simulation
(:func:`haptics.coupling.cosimulate`): with the same ``lag`` the live run and
the offline run are the same computation (``lag = 0`` is the
:class:`~haptics.coupling.Teleoperation` renderer itself); its
:meth:`~SplitCoupling.handle_force` runs in numpy in the device loop.

Passivity. The handle's own spring and damper (``K = force_scale scale k_c``,
``B``) are rendered without the lag, so the sampled-wall bound ``b/r^2 > K
(T/2 + t_d) + |B|`` (:meth:`~haptics.coupling.Teleoperation.passivity_margin`)
is unchanged for them. The lag acts on the proxy's feedback: seen from the handle the
free proxy (mass ``m_t``, drag ``c_t``) is the impedance ``Z(s) = (K + B s)
(1 - e^{-s tau} G(s)) / s`` with ``G = (k_c + b_c s) / (m_t s^2 + (c_t + b_c) s
+ k_c)`` and ``tau = lag T``; at low frequency the lag adds damping (``Re Z
-> K tau + ...``), at high frequency it may give energy back.
:meth:`SplitCoupling.lag_margin` evaluates ``b/r^2 - K (T/2 + t_d) + min Re
Z(j w)`` on a frequency grid up to Nyquist (positive: the free coupling stays
passive with the lag). Whatever the world behind does, the passivity controller
(:class:`~haptics.live_passivity.PassivityController`) sits at the device port
after this renderer: its observer sums what the handle actually received, the
lag's effect included, and its damper dissipates any excess.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["SplitCoupling"]


class SplitCoupling:
    """The teleoperation renderer with the world's anchor lagging ``lag`` samples (see the module docstring).

    Args:
      teleop: the :class:`~haptics.coupling.Teleoperation`.
      lag: samples between the world's anchor and the force rendered with it (0: no split).
      coupling: gains (default the teleoperation's).
    """

    def __init__(self, teleop, lag: int, coupling=None):
        if int(lag) < 0:
            raise ValueError(f"lag must be >= 0 samples, got {lag}")
        self.teleop = teleop
        self.coupling = teleop.coupling if coupling is None else coupling
        self.inner = teleop.renderer(self.coupling)
        self.lag = int(lag)

    def _terms(self, reading, velocity, xp):
        ws, c = self.teleop.workspace, self.coupling
        dtype = reading.dtype
        k_c = xp.asarray(c.stiffness, dtype)
        b_c = xp.asarray(c.damping, dtype)
        p_d = xp.asarray(ws.offset, dtype) + xp.asarray(ws.scale, dtype) * reading
        v_d = xp.asarray(ws.scale, dtype) * velocity
        return k_c * p_d + b_c * v_d

    def handle_force(self, reading, velocity, anchor, xp=jnp):
        """The handle's force command (N) for a ``reading`` (m), its ``velocity`` and the world's ``anchor`` (N)."""
        scale = xp.asarray(self.teleop.workspace.force_scale, reading.dtype)
        return -scale * (self._terms(reading, velocity, xp) - anchor)

    def anchor(self, reading, velocity, coupling_force, xp=jnp):
        """The world's anchor ``k_c p_d + b_c v_d - F_c`` of a sample (its coupling force ``F_c`` on the target)."""
        return self._terms(reading, velocity, xp) - coupling_force

    def initial_anchor(self, inner_state):
        """The anchor ``k_c p + b_c v`` of the proxy's initial state (what the hand feels before the world's)."""
        p, v = inner_state[0], inner_state[1]
        return jnp.asarray(self.coupling.stiffness, p.dtype) * p + jnp.asarray(self.coupling.damping, p.dtype) * v

    def init(self, device, dtype):
        inner = self.inner.init(device, dtype)
        ring = jnp.broadcast_to(self.initial_anchor(inner), (max(self.lag, 1), device.n_modules))
        return inner, jnp.array(ring)

    def world_sample(self, inner_state, reading, velocity):
        """The world's half of a sample: ``(inner state, anchor, info)`` (what the world's process runs)."""
        inner_state, _, info = self.inner.render(inner_state, reading, velocity)
        return inner_state, self.anchor(reading, velocity, info["coupling_force"]), info

    def render(self, state, reading, velocity):
        inner_state, ring = state
        inner_state, a, info = self.world_sample(inner_state, reading, velocity)
        if self.lag == 0:
            used = a
        else:
            used, ring = ring[0], jnp.concatenate([ring[1:], a[None]], axis=0)
        info = dict(info, anchor=a)
        return (inner_state, ring), self.handle_force(reading, velocity, used), info

    def lag_margin(self, n_freq: int = 2000):
        """``b/r^2 - K (T/2 + t_d) + min_w Re Z(j w)`` per DOF (N*s/m): the free proxy through the lag, to Nyquist.

        The continuous impedance of the module docstring plus the sampled-wall deficit of the handle's spring;
        with ``lag = 0`` it is :meth:`~haptics.coupling.Teleoperation.passivity_margin` with ``Re Z`` in place of
        ``-|B|`` (the proxy in series softens the spring).
        """
        tele, c = self.teleop, self.coupling
        dev = tele.device
        g = tele.workspace.force_scale * tele.workspace.scale
        k_c, b_c = (np.asarray(jax.device_get(x), np.float64) for x in (c.stiffness, c.damping))
        m, drag = (np.asarray(jax.device_get(x), np.float64) for x in (c.proxy_mass, c.proxy_drag))
        w = np.linspace(1e-3, np.pi / dev.period, n_freq)[:, None]
        s = 1j * w
        G = (k_c + b_c * s) / (m * s * s + (drag + b_c) * s + k_c)
        Z = g * (k_c + b_c * s) * (1 - np.exp(-s * self.lag * dev.period) * G) / s
        K = g * k_c
        sampled = K * (dev.period / 2 + dev.effective_delay())  # the sampled-wall deficit of the direct spring
        return np.asarray(dev.handle_damping(), np.float64) - sampled + np.min(Z.real, axis=0)
