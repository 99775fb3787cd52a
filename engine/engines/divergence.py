"""The bound an engine's model ZMP must stay within, and the error it gets when it does not.

An engine returns the ZMP its own model predicts (cart-table C1 X1, or the quadratic
system's C1 X1 + C2 X2). A pattern whose model ZMP is further than :data:`ZMP_BOUND` from the
ZMP reference, or whose state is not finite, is no walking pattern: the controller lost the
model (a linearisation that does not hold, a second block that the input drives off), and
such a pattern would be returned with the look of a result. :func:`check_output` (every
``generate``, every chunk of an engine.streaming session) raises
:class:`~engine.errors.DivergenceError` instead, naming the engine, the model and the first
sample out of bounds.

The bound, 0.1 m, is wider than any tracking error of a working engine (the model ZMP of the
four engines stays within 35 mm of the reference on both robots' envelope plans,
docs/results.md) and is half a TALOS sole's length (0.2 m): a model ZMP that far from
the reference is outside the support polygon the reference is drawn in.
"""

from __future__ import annotations

import numpy as np

from engine.errors import DivergenceError

ZMP_BOUND = 0.1  # [m] |p_model - p_ref| beyond which an engine has diverged


def describe_model(model, info: dict | None = None) -> str:
    """The model's name for an error message: robot, class and version (``info``: ModelVersion.to_json), or the cart-table."""
    if model is None:
        return "none (the cart-table alone)"
    from engine.models.store import model_class

    robot = (info or {}).get("robot") or model.provenance.get("robot", "?")
    version = (info or {}).get("version")
    return f"of {robot}, class {model_class(model)}" + (f", version {version}" if version else "")


def renamed(exc: DivergenceError, model: str) -> DivergenceError:
    """``exc`` naming ``model`` (describe_model with the stored version): a stepper's own check knows
    its model's arrays, not the robot and version the caller loaded it as."""
    value = float("inf") if exc.value is None else exc.value
    return DivergenceError(exc.engine, model, exc.sample, value, exc.bound)


def check_output(
    engine: str,
    u: np.ndarray,
    x1: np.ndarray,
    zmp: np.ndarray,
    zmp_reference: np.ndarray,
    model: str,
    k0: int = 0,
) -> None:
    """Raise DivergenceError at the first sample whose state is not finite or whose model ZMP leaves the bound.

    ``k0``: the index of the first row (a chunk of an on-line session).
    """
    e = zmp - zmp_reference
    with np.errstate(invalid="ignore", over="ignore"):
        inside = np.einsum("ij,ij->i", e, e) <= ZMP_BOUND**2  # False for NaN
    if inside.all() and np.isfinite(u).all() and np.isfinite(x1).all():
        return  # every sample in bounds (a stream checks every chunk: the common case in few operations)
    finite = np.isfinite(u).all(axis=1) & np.isfinite(x1).all(axis=1) & np.isfinite(zmp).all(axis=1)
    with np.errstate(invalid="ignore"):
        err = np.linalg.norm(np.where(finite[:, None], zmp - zmp_reference, 0.0), axis=1)
    bad = ~finite | (err > ZMP_BOUND)
    if bad.any():
        k = int(np.argmax(bad))
        raise DivergenceError(engine, model, k0 + k, float(err[k]) if finite[k] else float("inf"), ZMP_BOUND)
