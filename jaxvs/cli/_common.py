"""Shared by the ``jaxvs`` commands: argument types, the flag-to-config helpers, CLIError."""

from __future__ import annotations

import argparse
import math
import sys

from ..names import PAPER_FRAME_RATE


def table1_gains(switch: str):
    """Table 1's gains for ``switch`` (the sat values for the smooth switches
    the paper does not tabulate, as ``jaxvs.control.SMC.initial_params``)."""
    from ..control import make_controller

    return make_controller("smc", switch=switch).initial_params()


class CLIError(Exception):
    """A bad argument or file: printed as one line, exit status 2."""


#: Exit status of ``jaxvs tune`` when the objective diverged (the best gains
#: before it are exported); 2 is bad input, 0 success.
EXIT_DIVERGED = 3


#: A frame rate [fps] a camera has.
FPS_RANGE = (0.1, 1000.0)


def fps_arg(text):
    v = positive_float(text)
    if not FPS_RANGE[0] <= v <= FPS_RANGE[1]:
        raise argparse.ArgumentTypeError(f"must be a camera's frame rate, {FPS_RANGE[0]:g} to {FPS_RANGE[1]:g} fps, got {text[:40]}")
    return v


def positive_float(text):
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}")
    if not math.isfinite(v) or v <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive finite number, got {text!r}")
    return v


def nonnegative_float(text):
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}")
    if not math.isfinite(v) or v < 0:
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text!r}")
    return v


def int_at_least(minimum: int):
    def parse(text):
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not an integer: {text!r}")
        if v < minimum:
            raise argparse.ArgumentTypeError(f"must be >= {minimum}, got {text!r}")
        return v

    return parse


positive_int = int_at_least(1)


def bounded_int(lo: int, hi: int):
    at_least = int_at_least(lo)

    def parse(text):
        v = at_least(text)
        if v > hi:
            raise argparse.ArgumentTypeError(f"must be at most {hi}, got {text[:40]}")
        return v

    return parse


#: Seeds: 0 to 2**30 (derived seeds add offsets; JAX keys take 32-bit seeds
#: without x64).
MAX_SEED = 2**30
#: Shortest and longest run a duration flag may ask for [s]: at least 2
#: frames at 30 fps, at most an hour.
MIN_DURATION, MAX_DURATION = 2.0 / PAPER_FRAME_RATE, 3600.0


#: Most runs one command may ask for.
MAX_RUNS = 10**7


def seed_arg(text):
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text[:40]!r}")
    if not 0 <= v <= MAX_SEED:
        raise argparse.ArgumentTypeError(f"must be in [0, {MAX_SEED}], got {text[:40]}")
    return v


def duration_arg(text):
    v = positive_float(text)
    if not MIN_DURATION - 1e-9 <= v <= MAX_DURATION:
        raise argparse.ArgumentTypeError(f"must be between {MIN_DURATION:.3f} s (2 frames at 30 fps) and {MAX_DURATION:g} s, got {text[:40]}")
    return v


def runs_arg(text):
    v = positive_int(text)
    if v > MAX_RUNS:
        raise argparse.ArgumentTypeError(f"must be at most {MAX_RUNS}, got {text[:40]}")
    return v


def gains_of(args):
    """(gains, controller name, its settings, where they come from) of
    ``--params`` (the file's controller, [`jaxvs.io.gains_controller`][jaxvs.io.gains_controller])
    or Table 1 for ``--switch``."""
    from .. import io

    if getattr(args, "params", None):
        try:
            data, gains = io.read_gains(args.params)
            name, settings = io.gains_controller(data)
        except (FileNotFoundError, ValueError) as exc:
            raise CLIError(f"--params: {exc}") from exc
        return gains, name, settings, str(args.params)
    switch = getattr(args, "switch", None) or "sat"
    return table1_gains(switch), "smc", {"law": "implicit", "switch": switch}, f"Table 1 ({switch})"


def controller_label(settings: dict, name: str) -> str:
    """How the commands' summaries name a controller: its settings' values
    ("implicit sat" for the sliding-mode law), else its name."""
    return " ".join(str(v) for v in settings.values()) or name


def trajectories_of(name: str, runs: int, seed: int, duration: float | None):
    import jax

    from ..sim import scenarios as S

    from .._cli_checks import check_evaluation_fits

    default = {"exp1": 5.0, "exp2": 35.0}.get(name, 10.0)
    check_evaluation_fits(runs, int(round((duration or default) * PAPER_FRAME_RATE)), PAPER_FRAME_RATE)
    keys = jax.random.split(jax.random.key(seed), runs)
    if name == "exp1":
        return S.stack([S.exp1(duration or 5.0)] * runs)
    if name == "exp2":
        return S.stack([S.exp2(k, duration=duration or 35.0) for k in keys])
    n_steps = int(round((duration or 10.0) * PAPER_FRAME_RATE))
    return S.random_smooth_batch(keys, n_steps)


def sim_config_of(name: str, settings: dict, law: str | None, camera=None, sensing: str | None = None,
                  arm: str | None = None):
    """The loop of the controller ``name`` with ``settings`` (``--law``,
    ``law``, replacing the settings' law), camera, sensing and arm flags."""
    from ..control import make_controller
    from ..sim import DEFAULT_ARM, DEFAULT_SENSING, default_sim_config

    settings = dict(settings, **({"law": law} if law else {}))
    try:
        controller = make_controller(name, **settings)
    except ValueError as exc:
        raise CLIError(f"--law: {exc}" if law else str(exc)) from exc
    return default_sim_config(controller=controller, camera=camera, sensing=sensing or DEFAULT_SENSING, arm=arm or DEFAULT_ARM)


def resolution_arg(text):
    """WIDTHxHEIGHT -> the paper lens on a sensor of that many pixels (same field of view)."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT (e.g. 320x240), got {text!r}")
    if not (16 <= w <= 4096 and 16 <= h <= 4096) or w * 3 != h * 4:
        raise argparse.ArgumentTypeError(f"expected a 4:3 size between 16 and 4096 px (the paper sensor's aspect), got {text!r}")
    return w, h


def load_camera_flag(path, flag: str = "--camera"):
    from .. import camera_file

    try:
        return camera_file.load_camera(path)
    except (FileNotFoundError, ValueError) as exc:
        raise CLIError(f"{flag}: {exc}") from exc


def load_typed(path, flag, expected):
    from .. import io

    try:
        gains = io.load_gains(path)
    except (FileNotFoundError, ValueError) as exc:
        raise CLIError(f"{flag}: {exc}") from exc
    if type(gains).__name__ != expected:
        raise CLIError(f"{flag}: {path} holds {type(gains).__name__}, expected {expected}")
    return gains


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors (no usage dump): exit status 2."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {' '.join(message.split())[:2000]} (see {self.prog} --help)\n")


def exp2_cut_warning(duration: float | None, flag_context: str) -> None:
    """Warn when --duration ends Exp. II before some of its moves (the paper's 35 s run has all six)."""
    if duration is None:
        return
    from ..sim.scenarios import EXP2_MOVES

    starts = sorted({(axis, t0) for axis, t0, _, _ in EXP2_MOVES}, key=lambda m: m[1])
    last_tracked = max(t1 for _, _, t1, _ in EXP2_MOVES)
    seen = [m for m in starts if m[1] < duration]
    if not seen:
        print(f"jaxvs: warning: --duration {duration:g} s ends Exp. II{flag_context} before its first move "
              f"({starts[0][0]} at {starts[0][1]:g} s): those runs hold a still target", file=sys.stderr)
    elif duration < last_tracked:
        cut = ", ".join(f"{a} at {t:g} s" for a, t in starts if t >= duration) or "none"
        print(f"jaxvs: warning: --duration {duration:g} s cuts Exp. II{flag_context} short (the paper tracks its last move "
              f"until {last_tracked:g} s); moves not run: {cut}", file=sys.stderr)
