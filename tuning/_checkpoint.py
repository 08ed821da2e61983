"""Tuning checkpoints: what a checkpoint must match to be resumed, and its
atomic save and validated load."""

from __future__ import annotations

import dataclasses
import hashlib
import json

import jax
import jax.numpy as jnp
import numpy as np

from jaxvs.camera_file import camera_file_fields
from jaxvs.files import atomic_savez

#: The camera file's fields a config's hash and a checkpoint's identity keep (not its name).
CAMERA_HASH_KEYS = ("width", "height", "fx", "fy", "cx", "cy", "dist_coeffs")


CHECKPOINT_VERSION = 2


def checkpoint_identity(config, template) -> dict:
    """What a checkpoint must match to be resumed.

    Args:
        config: the run's [`TuneConfig`][tuning.TuneConfig].
        template: the pytree the checkpoint stores (raw gains, optimizer state, best raw gains).

    Returns:
        A JSON dict: the config (all but ``devices``; a camera file by its
            contents), the controller, and the tree structure and shapes of ``template``.
    """
    fields = dataclasses.asdict(config)
    fields.pop("devices")
    if config.objective == "mean-square":
        fields.pop("objective")  # as checkpoints written before the bounded objective recorded it
    fields["final_rest"] = config.rest
    if not config.rest:
        fields.pop("final_rest")
    if config.camera is not None:  # the camera's parameters, not the file's name (its contents may change)
        fields["camera"] = {k: v for k, v in camera_file_fields(config.camera).items() if k in CAMERA_HASH_KEYS}
    leaves, treedef = jax.tree_util.tree_flatten(template)
    identity = {"config": fields, "controller": config.controller, "treedef": str(treedef),
                "shapes": [list(np.shape(x)) for x in leaves]}
    return json.loads(json.dumps(identity))  # tuples as the lists a stored identity reads back as


def save_checkpoint(path, identity, step, raw, opt_state, best_raw, best_val, history, bad, stopped, diverged=False):
    leaves = jax.tree_util.tree_leaves((raw, opt_state, best_raw))
    if not all(np.all(np.isfinite(np.asarray(x))) for x in leaves if np.issubdtype(np.asarray(x).dtype, np.floating)):
        raise ValueError("refusing to checkpoint non-finite raw gains or optimizer state")
    arrays = {f"leaf{i}": np.asarray(x) for i, x in enumerate(leaves)}
    arrays.update(version=np.asarray(CHECKPOINT_VERSION), identity=np.asarray(json.dumps(identity, sort_keys=True)),
                  config_hash=np.asarray(hash_text(identity["config"])),
                  step=np.asarray(step), best_val=np.asarray(best_val), bad=np.asarray(bad), stopped=np.asarray(bool(stopped)),
                  diverged=np.asarray(bool(diverged)),
                  train_loss=np.asarray(history["train"], float), val_steps=np.asarray([s for s, _ in history["val"]], float),
                  val_loss=np.asarray([v for _, v in history["val"]], float),
                  cond_steps=np.asarray([s for s, _ in history.get("condition", [])], float),
                  cond_margin=np.asarray([v for _, v in history.get("condition", [])], float),
                  disc_steps=np.asarray([s for s, _ in history.get("discrete", [])], float),
                  disc_margin=np.asarray([v for _, v in history.get("discrete", [])], float))
    atomic_savez(path, **arrays)


def hash_text(fields) -> str:
    return hashlib.sha256(json.dumps(fields, sort_keys=True).encode()).hexdigest()[:16]


def identity_differences(stored: dict, current: dict) -> list:
    """Human-readable differences between two checkpoint identities.

    Args:
        stored: the checkpoint's identity.
        current: this run's ([`checkpoint_identity`][tuning.checkpoint_identity]).

    Returns:
        One line per differing field ("key: checkpoint ..., this run ..."); empty when they match.
    """
    out = []
    for key in sorted(set(stored["config"]) | set(current["config"])):
        a, b = stored["config"].get(key, "<absent>"), current["config"].get(key, "<absent>")
        if a != b:
            out.append(f"{key}: checkpoint {a!r}, this run {b!r}")
    for key in ("controller", "treedef", "shapes"):
        if stored.get(key) != current.get(key) and not any(d.startswith("controller") for d in out):
            out.append(f"{key} differs")
    return out


class CheckpointRefused(ValueError):
    """A readable checkpoint that must not be resumed."""


def load_checkpoint(path, template, identity):
    """(step, raw, opt_state, best_raw, best_val, history, bad, stopped,
    diverged) from ``path`` (diverged: the run stopped on a non-finite
    objective; False in checkpoints that predate the field); ValueError naming the file if it is unreadable, of an older
    format, or written by a run whose config or structure differs."""
    import zipfile

    try:
        with np.load(path, allow_pickle=False) as data:
            files = set(data.files)
            if "identity" not in files:
                raise CheckpointRefused(f"checkpoint {path} has no config record (written by an older jaxvs or another program); "
                                 f"start afresh without --resume or use another --out")
            stored = json.loads(str(data["identity"]))
            diff = identity_differences(stored, identity)
            if diff:
                raise CheckpointRefused(f"checkpoint {path} is from another run; " + "; ".join(diff[:4])
                                 + ("; ..." if len(diff) > 4 else ""))
            treedef = jax.tree_util.tree_structure(template)
            leaves = [jnp.asarray(data[f"leaf{i}"]) for i in range(treedef.num_leaves)]
            for leaf, ref in zip(leaves, jax.tree_util.tree_leaves(template)):
                if np.shape(leaf) != np.shape(ref):
                    raise CheckpointRefused(f"checkpoint {path}: a leaf has shape {np.shape(leaf)}, expected {np.shape(ref)}")
            raw, opt_state, best_raw = jax.tree_util.tree_unflatten(treedef, leaves)
            history = {"train": data["train_loss"].tolist(),
                       "val": list(zip(data["val_steps"].astype(int).tolist(), data["val_loss"].tolist())),
                       "condition": list(zip(data["cond_steps"].astype(int).tolist(), data["cond_margin"].tolist())),
                       "discrete": (list(zip(data["disc_steps"].astype(int).tolist(), data["disc_margin"].tolist()))
                                    if "disc_steps" in files else [])}
            return (int(data["step"]), raw, opt_state, best_raw, float(data["best_val"]), history, int(data["bad"]),
                    bool(data["stopped"]), bool(data["diverged"]) if "diverged" in files else False)
    except CheckpointRefused:
        raise
    except (OSError, KeyError, EOFError, ValueError, zipfile.BadZipFile) as exc:  # truncated, a pickle, a missing array
        raise ValueError(f"checkpoint {path} is unreadable ({type(exc).__name__}: {exc}); start afresh without --resume") from None
