"""The task-relevant signal-to-noise ratio of the fingertip pressure readings.

What a policy can learn from pressure is, first of all, whether the hand
holds the object. :func:`snr` measures how clearly the 12 readings of the
working hand tell the two apart across demonstrations:

.. math::

    \\mathrm{SNR} = \\lVert \\mu_h - \\mu_f \\rVert \\,/\\,
                   \\sqrt{(\\operatorname{tr}\\Sigma_h + \\operatorname{tr}\\Sigma_f) / 2}

where :math:`\\mu` and :math:`\\Sigma` (index :math:`h`: held, :math:`f`: free)
are the mean and covariance of the reading vectors over all ticks of all
demonstrations in the phases where the hand holds the object (lift,
transport, lower) and where it reaches for it (approach). The spread
includes everything that varies between ticks and demonstrations of the same
phase: dropouts, false positives, value noise, and which taxels a particular
grasp loads. ``PressureConfig.scaled`` (the ``pressure_noise`` option of the
environment) is the knob that lowers it.
"""

from __future__ import annotations

import numpy as np

from uaf_mini import layout

#: Operator segments in which the working hand holds the object, and in which it reaches for it.
HELD = ("lift", "transport", "lower", "settle")
FREE = ("approach",)


def pressure_patterns(env, seeds) -> list[dict]:
    """Pressure readings of both hands at every tick of operator demonstrations.

    Args:
        env: A :class:`uaf_mini.env.G1TaskEnv` (``render_cameras=False`` is fine).
        seeds: Trial seeds.

    Returns:
        One dict per tick in a :data:`HELD` or :data:`FREE` segment: ``seed``,
        ``side`` (the working hand), ``state`` (``"held"`` or ``"free"``) and
        ``reading`` (the working hand's 12 readings).
    """
    from uaf_mini.teleop.operator import EmulatedOperator

    idx = {side: layout.state_slice(f"{side}_hand", "pressure") for side in layout.SIDES}
    rows = []
    for seed in seeds:
        obs, _ = env.reset(seed=int(seed))
        op = EmulatedOperator(env, seed=int(seed))
        op.reset()
        for _ in range(100_000):
            action = op.act()
            state = "held" if op.phase in HELD else "free" if op.phase in FREE else None
            side = getattr(op._current, "side", None)
            if state is not None and side in idx:
                reading = obs[layout.STATE_KEY][idx[side]].copy()
                rows.append({"seed": int(seed), "side": side, "state": state, "reading": reading})
            if op.done:
                break
            obs, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                break
    return rows


def snr(rows: list[dict]) -> dict:
    """The SNR of :func:`pressure_patterns` rows, with its parts.

    Returns:
        ``signal`` (distance of the class means), ``noise`` (pooled spread),
        ``snr``, ``held_on`` and ``free_on`` (the fraction of valid readings
        in each state) and the tick counts.
    """
    held = np.array([r["reading"] for r in rows if r["state"] == "held"], dtype=float)
    free = np.array([r["reading"] for r in rows if r["state"] == "free"], dtype=float)
    if len(held) < 2 or len(free) < 2:
        raise ValueError("need at least two ticks of each state (held and free) to measure the SNR")
    signal = float(np.linalg.norm(held.mean(0) - free.mean(0)))
    noise = float(np.sqrt((held.var(0).sum() + free.var(0).sum()) / 2))
    from uaf_mini.sim.sensors import NO_READING

    return {
        "signal": signal,
        "noise": noise,
        "snr": signal / noise if noise > 0 else float("inf"),
        "held_on": float(np.mean(held > NO_READING)),
        "free_on": float(np.mean(free > NO_READING)),
        "held_ticks": len(held),
        "free_ticks": len(free),
    }


def snr_sweep(task: str, seeds, noise_levels=(0.0, 0.5, 1.0, 2.0, 4.0, 8.0), scale: str | None = None):
    """:func:`snr` at each level of the pressure noise knob (``PressureConfig.scaled``).

    Returns:
        A list of dicts, one per level: ``noise_level`` plus the fields of :func:`snr`.
    """
    import uaf_mini

    out = []
    for k in noise_levels:
        env = uaf_mini.make_env(task, scale=scale, render_cameras=False, pressure_noise=float(k))
        out.append({"noise_level": float(k), **snr(pressure_patterns(env, seeds))})
        env.close()
    return out
