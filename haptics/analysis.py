"""Analysis of a device and of its coupled loop: frequency response, passivity, Z-width, gain tuning.

* :func:`force_response`: the device plant's force transfer ``H(j w)`` from
  the commanded handle force to the force on the operator's hand, in closed
  form for the linear part (amplifier lag, moving mass, viscous damping,
  hand impedance; Coulomb friction, saturation and the stops left out):

      H = Z_h / ((Z_h + M_d s^2 + b_d s) (1 + tau s)),   Z_h = m_h s^2 + b_h s + k_h,

  with ``M_d = (m + m_arm r^2) / r^2`` and ``b_d = b / r^2`` the module at
  the handle. :func:`bandwidth` is its -3 dB frequency; :func:`measured_response`
  measures the same thing on the simulated, sampled plant (a sinusoidal
  command and a one-bin Fourier transform over whole periods).
* :func:`closed_loop_response`: the teleoperation loop, how the target
  follows the operator's gesture (its -3 dB bandwidth) and the impedance
  felt at the handle against the world's own, seen through the workspace.
* Passivity: the bound of a sampled wall (:meth:`Device.max_passive_stiffness
  <haptics.device.Device.max_passive_stiffness>`) and the time-domain energy
  observer of the hand-device port (``trace["energy"]`` of
  :func:`~haptics.coupling.cosimulate`), probed by :func:`passivity_probe`: a
  stiff hand (:func:`probe_hand`, a near position source) pressing into the
  wall and vibrating, never leaving it. :func:`wall_energy` runs it for a
  batch of walls; :func:`z_width` maps which linear (stiffness, damping)
  impedances stay passive under :func:`impedance_probe` vibrations at the
  frequencies where each side of the bound shows.
* :func:`tune_gains`: virtual-coupling gains by gradient (optax adam) that
  make the felt force closest to the world's over a batch of randomized
  operators, parametrised inside a passivity margin.

Plots (:func:`bode_plot`, :func:`z_width_plot`) need matplotlib; they never choose its backend.
"""

from __future__ import annotations

import math
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from haptics import coupling as coupling_lib
from haptics.operator import Hand
from mass_net.files import atomic_target

__all__ = [
    "bandwidth",
    "bode_plot",
    "closed_loop_response",
    "critical_frequency",
    "device_bandwidth",
    "force_response",
    "impedance_probe",
    "measured_response",
    "passivity_probe",
    "probe_hand",
    "transparency_error",
    "tune_gains",
    "wall_energy",
    "z_width",
    "z_width_plot",
]


def probe_hand(device) -> Hand:
    """A massless, stiff grip that makes the hand nearly a position source (for passivity probes).

    Its stiffness and damping are the largest the plant's substep keeps well
    inside the stability condition on the lightest module (``K = 0.2 m``,
    ``Z = 0.25 m`` per substep), which puts its corner above 1 kHz.
    """
    r = float(np.min(device.ratio))
    m = (
        float(np.min(np.broadcast_to(np.asarray(device.module.moving_mass), (device.n_modules,))))
        + float(np.min(device.arm_mass)) * r * r
    )
    h = device.substep
    return Hand(mass=0.0, damping=0.25 * m / (r * r * h), stiffness=0.2 * m / (r * r * h * h))


def _module_value(device, name, dof):
    return float(np.broadcast_to(np.asarray(getattr(device.module, name), np.float64), (device.n_modules,))[dof])


def force_response(device, frequencies, hand: Hand | None = None, *, dof: int = 0) -> np.ndarray:
    """``H(j 2 pi f)``: commanded handle force to the force on the hand (complex, linear range)."""
    hand = Hand() if hand is None else hand
    s = 2j * np.pi * np.asarray(frequencies, np.float64)
    r = float(device.ratio[dof])
    m_d = (_module_value(device, "moving_mass", dof) + float(device.arm_mass[dof]) * r * r) / (r * r)
    b_d = _module_value(device, "damping", dof) / (r * r)
    tau = _module_value(device, "amplifier_lag", dof)
    m_h, b_h, k_h = (float(np.asarray(v).reshape(-1)[0]) for v in (hand.mass, hand.damping, hand.stiffness))
    z_h = m_h * s * s + b_h * s + k_h
    return z_h / ((z_h + m_d * s * s + b_d * s) * (1.0 + tau * s))


def bandwidth(frequencies, response) -> float:
    """First frequency (Hz) where ``|response|`` falls 3 dB below its value at the lowest frequency.

    Interpolated in log-frequency between the bracketing points; ``inf`` if it never does.
    """
    f = np.asarray(frequencies, np.float64)
    mag = 20 * np.log10(np.maximum(np.abs(np.asarray(response)), 1e-300))
    level = mag[0] - 3.0103
    below = np.nonzero(mag < level)[0]
    if len(below) == 0:
        return math.inf
    i = int(below[0])
    if i == 0:
        return float(f[0])
    a, b = mag[i - 1], mag[i]
    w = (a - level) / (a - b)
    return float(np.exp(np.log(f[i - 1]) + w * (np.log(f[i]) - np.log(f[i - 1]))))


def device_bandwidth(device, hand: Hand | None = None, *, dof: int = 0) -> float:
    """Force bandwidth (Hz) of the plant into ``hand`` (default hand), from :func:`force_response`."""
    f = np.logspace(-1, 5, 4000)
    return bandwidth(f, force_response(device, f, hand, dof=dof))


class _Sinusoid:
    """An open-loop renderer: handle force ``A sin(w t_k)`` on DOF 0 at sample ``k`` (held)."""

    def __init__(self, device, amplitude, frequency):
        self.n = device.n_modules
        self.period = device.period
        self.amplitude = amplitude
        self.frequency = frequency

    def init(self, device, dtype):
        return jnp.zeros((), jnp.int32)

    def render(self, k, reading, velocity):
        t = k.astype(reading.dtype) * self.period
        f = self.amplitude * jnp.sin(2 * jnp.pi * self.frequency * t)
        force = jnp.zeros(self.n, reading.dtype).at[0].set(f)
        return k + 1, force, {}


def _one_bin(signal, t, frequency):
    """Complex amplitude of ``signal`` at ``frequency`` over ``t`` (whole periods)."""
    w = 2 * jnp.pi * frequency
    return 2 * jnp.mean(signal * jnp.exp(-1j * w * t))


def measured_response(device, frequencies, hand: Hand | None = None, *, amplitude=1.0, periods=20, settle=10):
    """``F_hand / F_cmd`` (complex) of the simulated, sampled plant at each frequency.

    The command is ``amplitude sin(w t)`` held at the haptic rate (so the
    result includes the hold, the computation delay and the period
    averaging); after ``settle`` periods, ``periods`` whole periods are
    Fourier-analysed at ``w``. Run it at a high haptic rate to compare with
    the continuous :func:`force_response`.
    """
    hand = Hand() if hand is None else hand
    out = []
    rate = device.haptic_rate
    for f in np.atleast_1d(np.asarray(frequencies, np.float64)):
        cycles = settle + periods
        n = max(int(round(cycles * rate / f)), 8)
        g = np.zeros((n + 1, device.n_modules), np.float64)
        renderer = _Sinusoid(device, amplitude, float(f))  # its frequency is a constant: one compile per frequency
        run = jax.jit(lambda gg, hh, r=renderer: coupling_lib.cosimulate(device, r, gg, hand=hh))
        *_, trace = run(jnp.asarray(g, jnp.float32), hand)
        t0 = settle / f
        k0 = int(math.ceil(t0 * rate))
        k1 = k0 + int(round(periods * rate / f))
        felt = np.asarray(trace["felt_force"][k0:k1, 0], np.float64)
        # the felt force is the period average, centred half a period before each sample's end
        tk = (np.arange(k0, k1) + 0.5) / rate
        cmd_t = np.arange(k0, k1) / rate
        cmd = amplitude * np.sin(2 * np.pi * f * cmd_t)
        out.append(complex(_one_bin(felt, tk, f) / _one_bin(cmd, cmd_t, f)))
    return np.asarray(out)


def passivity_probe(device, *, frequency=20.0, depth=2e-3, amplitude=1e-3, duration=2.0, approach=0.1):
    """Intended handle positions ``(n + 1, n_dof)`` for a wall at 0: from ``-1 mm`` into ``depth``, then vibrating.

    The vibration has ``amplitude`` at 20 Hz (where the stiffness side of the
    bound shows) or, for ``frequency`` above 20 Hz, the same peak velocity at
    ``frequency`` (where the damping side shows). With :func:`probe_hand` the
    handle follows and stays in contact (``depth > amplitude``), so the energy
    observer sees the wall alone.
    """
    rate = device.haptic_rate
    t = np.arange(int(round(duration * rate)) + 1) / rate
    u = np.clip(t / approach, 0.0, 1.0)
    s = 10 * u**3 - 15 * u**4 + 6 * u**5
    on = np.clip((t - approach) / 0.1, 0.0, 1.0)
    amp = amplitude * min(1.0, 20.0 / frequency)
    y = -1e-3 + (1e-3 + depth) * s + on * amp * np.sin(2 * np.pi * frequency * t)
    return np.repeat(y[:, None], device.n_modules, axis=1)


def impedance_probe(device, frequency, *, amplitude=1e-3, duration=1.0):
    """Intended handle positions ``(n + 1, n_dof)``: a vibration about 0 at ``frequency`` (Hz), from rest.

    The amplitude is ``amplitude`` at 20 Hz and lower above, keeping the same
    peak velocity (so that the probe's energy is comparable across frequencies).
    """
    rate = device.haptic_rate
    t = np.arange(int(round(duration * rate)) + 1) / rate
    amp = amplitude * min(1.0, 20.0 / frequency)
    y = np.clip(t / 0.1, 0.0, 1.0) * amp * np.sin(2 * np.pi * frequency * t)
    return np.repeat(y[:, None], device.n_modules, axis=1)


def critical_frequency(device) -> float:
    """``1 / (4 (T/2 + t_d))`` (Hz): where the loop's lag reaches 90 degrees and a virtual damper turns active."""
    return 1.0 / (4.0 * (device.period / 2 + device.effective_delay()))


def wall_energy(
    device, stiffness, damping, *, gesture=None, hand: Hand | None = None, unilateral=True, dtype=jnp.float32
):
    """Energy observer over time for a batch of sampled walls.

    Args:
      stiffness, damping: ``(batch,)`` wall gains at the handle (N/m, N*s/m).
      gesture: intended positions (default :func:`passivity_probe` at 20 Hz).
      hand: default :func:`probe_hand`.
      unilateral: a wall (default) or the linear impedance on both sides.

    Returns:
      ``(batch, n_samples)`` energy the hand has put into the device (J):
      a passive wall keeps it non-negative.
    """
    g = jnp.asarray(passivity_probe(device) if gesture is None else gesture, dtype)
    hand = probe_hand(device) if hand is None else hand

    def one(k, b):
        wall = coupling_lib.VirtualWall(stiffness=k, damping=b, unilateral=unilateral)
        *_, trace = coupling_lib.cosimulate(device, wall, g, hand=hand, record=lambda out, info: out["energy"])
        return trace

    k = jnp.asarray(stiffness, dtype).reshape(-1)
    b = jnp.broadcast_to(jnp.asarray(damping, dtype), k.shape)
    return jax.jit(jax.vmap(one))(k, b)


def z_width(device, stiffness, damping, *, probes=None, hand: Hand | None = None, tolerance=1e-6):
    """Which linear impedances ``K + B s`` render passively: ``(n_stiffness, n_damping)`` booleans.

    An impedance is passive when its energy observer never falls below
    ``-tolerance`` (J) under any of the ``probes`` (default
    :func:`impedance_probe` at 20 Hz, where the stiffness side of the bound
    shows, and at 1 and 1.5 times :func:`critical_frequency`, where the
    damping side does).
    """
    k = np.asarray(stiffness, np.float64)
    b = np.asarray(damping, np.float64)
    kk, bb = np.meshgrid(k, b, indexing="ij")
    if probes is None:
        fc = critical_frequency(device)
        probes = [impedance_probe(device, f) for f in (20.0, fc, 1.5 * fc)]
    passive = np.ones(kk.size, bool)
    for g in probes:
        energy = np.asarray(wall_energy(device, kk.ravel(), bb.ravel(), gesture=g, hand=hand, unilateral=False))
        passive &= energy.min(axis=1) >= -tolerance
    return passive.reshape(kk.shape)


def closed_loop_response(teleop, frequencies, hand: Hand | None = None, *, amplitude=1e-3, settle_s=None):
    """The teleoperation loop's frequency responses, from one batched run over ``frequencies`` (Hz).

    The operator's intended motion is a sinusoid of ``amplitude`` (m) about the
    handle's start on DOF 0, one rollout per frequency (``jax.vmap``), all of
    the same length: ``settle_s`` (default 2 periods of the lowest frequency)
    and then whole periods for the Fourier coefficients. ``teleop`` is a
    :class:`~haptics.coupling.Teleoperation`, usually over a
    :class:`~haptics.coupling.SpringWorld`.

    Returns:
      a dict of complex ``(n_frequencies,)`` arrays: ``tracking``, the
      target's motion in the world per intended motion mapped into it (its
      -3 dB :func:`bandwidth` is how fast a gesture moves the target);
      ``felt_impedance``, the hand's push per handle displacement (N/m);
      ``ideal_impedance``, the world's impedance seen through the workspace,
      ``force_scale * scale * (k + j w b)`` (N/m; for a
      :class:`~haptics.coupling.SpringWorld`, else ``None``).
    """
    hand = Hand() if hand is None else hand
    dev = teleop.device
    ws = teleop.workspace
    env = teleop.environment
    rate = dev.haptic_rate
    f = np.atleast_1d(np.asarray(frequencies, np.float64))
    settle_s = 2.0 / f.min() if settle_s is None else float(settle_s)
    n = int(round((settle_s + 4.0 / f.min()) * rate))
    y0 = ws.to_handle(teleop.start if teleop.start is not None else ws.offset)
    t = np.arange(n + 1) / rate
    g = np.broadcast_to(y0, (len(f), n + 1, len(y0))).copy()
    g[:, :, 0] += amplitude * np.sin(2 * np.pi * f[:, None] * t[None])

    def one(gs):
        *_, tr = coupling_lib.cosimulate(
            dev,
            teleop.renderer(),
            gs,
            hand=hand,
            record=lambda out, info: (out["felt_force"], out["handle"], info["target"]),
        )
        return tr

    felt, handle, target = (np.asarray(a, np.float64) for a in jax.jit(jax.vmap(one))(jnp.asarray(g, jnp.float32)))
    t_end = t[1:]  # the end of each period
    k0 = int(math.ceil(settle_s * rate))
    out = {k: np.zeros(len(f), complex) for k in ("tracking", "felt_impedance")}
    for i, fi in enumerate(f):
        whole = int(np.floor((n - k0) * fi / rate)) * rate / fi  # samples in whole periods
        lo = n - int(round(whole))
        sl = slice(lo, n)
        y = _one_bin(handle[i, sl, 0] - y0[0], t_end[sl], fi)
        intended = _one_bin(g[i, 1:, 0][sl] - y0[0], t_end[sl], fi)
        p = _one_bin(target[i, sl, 0] - (ws.offset[0] + ws.scale * y0[0]), t_end[sl], fi)
        force = _one_bin(felt[i, sl, 0], t_end[sl] - 0.5 / rate, fi)  # period averages
        out["tracking"][i] = complex(p / (ws.scale * intended))
        out["felt_impedance"][i] = complex(-force / y)
    out["ideal_impedance"] = None
    if isinstance(env, coupling_lib.SpringWorld):
        k_w = float(np.asarray(env.stiffness).reshape(-1)[0])
        b_w = float(np.asarray(env.damping).reshape(-1)[0])
        out["ideal_impedance"] = ws.force_scale * ws.scale * (k_w + 2j * np.pi * f * b_w)
    return out


def transparency_error(teleop, coupling, hands, gesture, *, dtype=jnp.float32):
    """Mean over operators of ``sum (F_felt - F_ideal)^2 / sum F_ideal^2`` (traceable in the gains).

    ``F_ideal`` is the force the world (a :class:`~haptics.coupling.SpringWorld`)
    would put on the hand if the target were rigidly where the handle maps:
    ``-force_scale * (k (p_d - anchor) + b v_d)``.
    """
    env = teleop.environment
    ws = teleop.workspace
    g = jnp.asarray(gesture, dtype)

    def one(hand):
        *_, tr = coupling_lib.cosimulate(teleop.device, teleop.renderer(coupling), g, hand=hand)
        p_d = ws.to_world(tr["handle"])
        v = jnp.diff(tr["handle"], axis=0, prepend=g[:1]) / teleop.device.period
        ideal = -ws.force_scale * (env.stiffness * (p_d - env.anchor) + env.damping * ws.scale * v)
        # the felt force is the handle's push on the hand, plus the device's own inertia and damping
        err = tr["felt_force"] - ideal
        return jnp.sum(err**2) / jnp.maximum(jnp.sum(ideal**2), 1e-30)

    return jnp.mean(jax.vmap(one)(hands))


def tune_gains(teleop, hands, gesture, *, iters=40, learning_rate=0.2, margin=0.8, progress=None):
    """Virtual-coupling gains that minimise :func:`transparency_error`, passive by construction.

    The gains are parametrised inside the passivity margin: with the budget
    ``margin * b / r^2`` of the handle's damping, a fraction ``u = sigmoid(a)``
    of it is used and split ``v = sigmoid(c)`` to the spring, ``1 - v`` to the
    damper:

        K (T/2 + t_d) = u v margin b / r^2,    |B| = u (1 - v) margin b / r^2,

    so every iterate satisfies ``K (T/2 + t_d) + |B| <= margin * b / r^2``;
    adam moves ``(a, c)``. The proxy's mass and drag are kept. Iterates with
    a non-finite loss or gradient are rejected and stop the search.

    Returns:
      a dict: ``coupling`` (the best :class:`~haptics.coupling.VirtualCoupling`),
      ``initial`` and ``final`` transparency errors, ``margin`` (N*s/m, the
      passivity margin ``b/r^2 - K (T/2 + t_d) - |B|`` of the tuned gains),
      ``history`` (``[{"iter", "error", "stiffness", "damping", "budget_used", "rejected"}]``),
      ``rejected`` (count) and ``wall_s``.
    """
    import optax

    dev = teleop.device
    b_d = float(np.min(dev.handle_damping()))
    t_eff = dev.period / 2 + dev.effective_delay()
    g = teleop.workspace.force_scale * teleop.workspace.scale
    budget = margin * b_d
    c0 = teleop.coupling

    def gains(theta):
        u, v = jax.nn.sigmoid(theta[0]), jax.nn.sigmoid(theta[1])
        return c0.replace(stiffness=u * v * budget / (g * t_eff), damping=u * (1 - v) * budget / g)

    def logit(p):
        p = min(max(p, 1e-4), 1 - 1e-4)
        return math.log(p / (1 - p))

    spring = g * float(c0.stiffness) * t_eff
    damper = g * abs(float(c0.damping))
    used0 = (spring + damper) / budget
    theta = jnp.asarray([logit(used0), logit(spring / max(spring + damper, 1e-30))], jnp.float32)
    value_and_grad = jax.jit(jax.value_and_grad(lambda th: transparency_error(teleop, gains(th), hands, gesture)))
    opt = optax.adam(learning_rate)
    state = opt.init(theta)
    history, rejected = [], 0
    start = time.perf_counter()
    best_err, best_theta, initial = math.inf, theta, None
    for it in range(iters):
        err, grad = value_and_grad(theta)
        err = float(err)
        ok = math.isfinite(err) and bool(jnp.all(jnp.isfinite(grad)))
        c = gains(theta)
        if initial is None:
            initial = err
        history.append(
            {
                "iter": it,
                "error": err,
                "stiffness": float(c.stiffness),
                "damping": float(c.damping),
                "budget_used": float(jax.nn.sigmoid(theta[0])) * margin,
                "rejected": not ok,
            }
        )
        if progress is not None:
            progress(history[-1])
        if not ok:
            rejected += 1
            break
        if err < best_err:
            best_err, best_theta = err, theta
        updates, state = opt.update(grad, state)
        theta = optax.apply_updates(theta, updates)
    best = gains(best_theta)
    tuned = c0.replace(stiffness=float(best.stiffness), damping=float(best.damping))
    return {
        "coupling": tuned,
        "initial": initial,
        "final": best_err if math.isfinite(best_err) else initial,
        "margin": float(np.min(np.asarray(teleop.passivity_margin(tuned)))),
        "history": history,
        "rejected": rejected,
        "wall_s": time.perf_counter() - start,
    }


def bode_plot(frequencies, responses, path=None, *, labels=None, title="force response"):
    """Magnitude (dB) and phase (deg) of one or more complex responses against frequency (Hz).

    Args:
      frequencies: ``(n,)`` (Hz), or a list of such arrays, one per response.
      responses: ``(n,)`` complex, or a list of them.
      path: image file to write (format from its suffix; none: PNG), or ``None`` to return a pyplot figure
        for the caller to show (see :func:`_figure`).
      labels: one legend label per response, or ``None``.

    Returns:
      the :class:`matplotlib.figure.Figure`; its ``axes`` are ``[magnitude, phase]``.
    """
    fig = _figure(path, figsize=(6.4, 5.2))
    ax_m, ax_p = fig.subplots(2, 1, sharex=True)
    if isinstance(responses, np.ndarray) and responses.ndim == 1:
        responses = [responses]
    labels = labels or [None] * len(responses)
    for (f, h), label in zip(
        zip([frequencies] * len(responses) if not isinstance(frequencies, list) else frequencies, responses), labels
    ):
        ax_m.semilogx(f, 20 * np.log10(np.abs(h)), label=label)
        ax_p.semilogx(f, np.degrees(np.unwrap(np.angle(h))), label=label)
    ax_m.axhline(-3.0103, color="0.6", lw=0.8, ls="--")
    ax_m.set_ylabel("magnitude (dB)")
    ax_p.set_ylabel("phase (deg)")
    ax_p.set_xlabel("frequency (Hz)")
    ax_m.set_title(title)
    if any(labels):
        ax_m.legend()
    for ax in (ax_m, ax_p):
        ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    if path is not None:
        _save(fig, path)
    return fig


def z_width_plot(stiffness, damping, passive, path=None, *, device=None):
    """The Z-width map: passive pairs shaded, the analytic bound ``b/r^2 = K (T/2 + t_d) + |B|`` drawn.

    Args:
      stiffness: ``(n_k,)`` wall stiffnesses (N/m), the rows of ``passive``.
      damping: ``(n_b,)`` wall dampings (N*s/m), its columns.
      passive: ``(n_k, n_b)`` bool, as :func:`z_width` returns.
      path: image file to write, or ``None`` to return a pyplot figure for the caller to show (see :func:`_figure`).
      device: the :class:`~haptics.device.Device` whose analytic bound to draw, or ``None``.

    Returns:
      the :class:`matplotlib.figure.Figure`.
    """
    fig = _figure(path, figsize=(6.0, 4.4))
    ax = fig.subplots()
    k = np.asarray(stiffness)
    b = np.asarray(damping)
    ax.pcolormesh(b, k, np.asarray(passive, float), cmap="Greens", vmin=0, vmax=1.4, shading="nearest")
    if device is not None:
        t = device.period / 2 + device.effective_delay()
        bd = float(np.min(device.handle_damping()))
        bb = np.linspace(b.min(), b.max(), 100)
        ax.plot(bb, np.maximum(bd - np.abs(bb), 0) / t, "k--", label="b/r^2 = K (T/2 + t_d) + |B|")
        ax.legend(loc="upper right")
    ax.set_xlabel("wall damping B (N*s/m)")
    ax.set_ylabel("wall stiffness K (N/m)")
    ax.set_title("Z-width: passive walls (shaded)")
    fig.tight_layout()
    if path is not None:
        _save(fig, path)
    return fig


def _figure(path, **kwargs):
    """An empty figure for a plot that goes to the image file ``path``, or, when ``path`` is ``None``, to the screen.

    A library never chooses matplotlib's backend: switching it (``matplotlib.use``) in a Jupyter kernel
    silences every later ``plt.show()``. A figure for a file is a bare :class:`~matplotlib.figure.Figure`
    on an Agg canvas, which needs no display and stays out of pyplot's list of open figures; one to show
    is pyplot's, drawn by whatever backend the caller has (inline in a notebook).
    """
    if path is None:
        import matplotlib.pyplot as plt

        return plt.figure(**kwargs)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(**kwargs)
    FigureCanvasAgg(fig)
    return fig


def _save(fig, path):
    """``fig`` to the image file ``path`` (its format from the suffix; none: PNG), atomically."""
    suffix = os.path.splitext(os.fspath(path))[1] or ".png"
    with atomic_target(path, suffix=suffix) as tmp:
        fig.savefig(tmp)
