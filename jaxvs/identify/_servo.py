"""The arm part of identification: the command latency [frames] and the
servo's time constant [s], from the commands sent against the joints read.

Model ([`jaxvs.sim.actuator.servo_step`][jaxvs.sim.actuator.servo_step]): the joint rate w_k = (q_{k+1}
- q_k) / T follows the command sent d frames earlier through a first-order
lag, ``w_k = w_{k-1} + a (c_{k-d} - w_{k-1})`` with ``a = 1 - exp(-T/tau)``.
For each latency d the gain a is the linear least-squares fit over the
joints (each joint's rates in units of its speed limit), with its standard
error (at least `MODEL_TOLERANCE`); d is the one with the smallest residual. Frames where the arm's
acceleration or speed limit may have cut the motion (a change or a rate
within 10 % of the limit) are left out: the lag alone does not describe them.
"""

from __future__ import annotations

import math

import numpy as np

#: Latencies tried [frames].
MAX_LATENCY = 10
#: The latency is identified when the runner-up's residual exceeds the best's by this factor.
LATENCY_CONTRAST = 1.5
#: The lag gain's interval is at least +-this fraction of the gain's distance from 1 (so of tau): the
#: first-order lag is a model of the servo, and a noise-free log (encoders read to the last bit) would
#: otherwise claim its time constant to a millionth.
MODEL_TOLERANCE = 0.01
#: The least excitation: RMS of the command changes [fraction of the speed limit per frame].
MIN_EXCITATION = 1e-3
_LIMIT_FRACTION = 0.9


def fit_servo(log, robot, acceleration_time: float, z: float = 1.959964):
    """A dict with latency (int or None), tau [s] with its interval, and
    the reasons when not identified."""
    T = float(np.median(np.diff(log.t)))
    speed = np.asarray(robot.speed, np.float64)
    w = np.diff(log.joints, axis=0) / np.diff(log.t)[:, None] / speed  # (N-1, J): w_k, k = 0..N-2
    c = log.commands[:-1] / speed  # c_k sent after frame k
    n = w.shape[0]
    out = {"latency": None, "tau": None, "tau_interval": None, "latency_reason": "", "tau_reason": "", "frames": 0}
    step = T / acceleration_time if acceleration_time > 0 else np.inf
    excitation = float(np.sqrt(np.mean(np.diff(c, axis=0) ** 2))) if n > 2 else 0.0
    if excitation < MIN_EXCITATION:
        why = (f"the commands hardly vary (RMS change {excitation:.1e} of the speed limit per frame, "
               f"at least {MIN_EXCITATION:g} needed): nothing to time the arm's response by")
        out.update(latency_reason=why, tau_reason=why)
        return out
    fits = []
    for d in range(min(MAX_LATENCY, n - 3) + 1):
        k = np.arange(max(d, 1), n)  # w_k from w_{k-1} and c_{k-d}
        dw = w[k] - w[k - 1]
        x = c[k - d] - w[k - 1]
        ok = (np.abs(dw) < _LIMIT_FRACTION * step) & (np.abs(w[k]) < _LIMIT_FRACTION)
        dw, x = dw[ok], x[ok]
        sxx = float(np.sum(x * x))
        if sxx <= 0:
            continue
        a = float(np.sum(x * dw) / sxx)
        rss = float(np.sum((dw - a * x) ** 2))
        fits.append((rss, d, a, sxx, dw.size))
    if not fits:
        out.update(latency_reason="no frame left to fit", tau_reason="no frame left to fit")
        return out
    fits.sort()
    rss, d, a, sxx, m = fits[0]
    out["frames"] = m
    runner_up = fits[1][0] if len(fits) > 1 else math.inf
    if runner_up < LATENCY_CONTRAST * max(rss, 1e-300) and rss > 1e-20:
        out["latency_reason"] = (f"latencies {d} and {fits[1][1]} frames fit about as well (residuals "
                                 f"{runner_up / max(rss, 1e-300):.2f}x apart, {LATENCY_CONTRAST}x needed)")
    else:
        out["latency"] = d
    se = math.sqrt(rss / max(m - 1, 1) / sxx)
    half = max(z * se, MODEL_TOLERANCE * abs(1.0 - a) if a < 1.0 else 0.0)
    lo, hi = a - half, a + half

    def tau(gain):
        if gain >= 1.0:
            return 0.0
        if gain <= 0.0:
            return math.inf
        return -T / math.log1p(-gain)

    if a <= 0 or lo <= 0:
        out["tau_reason"] = (f"the joints do not follow the commands (lag gain {a:.3f} +- {half:.3f} per frame): "
                             f"no servo time constant fits")
        out["tau_interval"] = (tau(min(hi, 1.0)), math.inf)
        return out
    out["tau"] = tau(min(a, 1.0))
    out["tau_interval"] = (tau(min(hi, 1.0)), tau(lo))
    return out
