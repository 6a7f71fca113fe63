"""Inverse-dynamics NARX networks trained on the physical regressor (pose, velocity, acceleration) that their lags carry,
and folded into the plain lag layout that every NARX consumer reads.

A NARX of pose lags (eq. (7) with ``n_qp >= 3``, ``n_Q = 0``, input delay 0) sees the velocity and acceleration
only as tiny differences of nearly equal inputs, so its first layer must learn weights like
``(2, -5, 4, -1) / T^2`` from an ill-conditioned problem. The same network written on the physical regressor
``f = A x`` of :class:`symbolic.pgk6.hybrid.MotionLayout` (``x`` the lag regressor, ``A`` its backward
differences) trains on well-scaled inputs; since ``f`` is linear in ``x``, the trained first layer folds back
exactly (:func:`fold`):

    W1 f_s + b1 = (W1 D_f^-1 A D_x) x_s + b1 + W1 D_f^-1 (A o_x - o_f)

(``f_s = (f - o_f) / d_f`` and ``x_s = (x - o_x) / d_x`` the two scalings). The folded model is an ordinary
:class:`~cosim.identification.narx.NARX` on the pose (and velocity) channels with the layout's lags: it saves,
exports to ONNX and to a ``NARX_<name>`` FMU and streams in :class:`~cosim.identification.blocks.NarxOnnxBlock`
exactly as any other, fed by the pose alone. With no output lags its free run is its one-step prediction.
"""

from __future__ import annotations

import numpy as np

from cosim.identification.narx import NARX
from symbolic.conventions import N_LEGS
from symbolic.pgk6.hybrid import FEATURE_NAMES, FEATURE_UNITS, MotionLayout

__all__ = ["PhysicalNarx", "fit_feature_narx", "features_and_targets", "fold"]

_QM_NAMES = tuple(f"Qm_{i}" for i in range(1, N_LEGS + 1))


def fit_feature_narx(features, targets, *, output_names=_QM_NAMES, output_units=("N",) * N_LEGS,
                     **narx_params) -> NARX:
    """A static NARX (input lags 1, delay 0, no output lags) on the physical regressor ``features`` (N, 18).

    ``narx_params`` go to :class:`~cosim.identification.narx.NARX` (``hidden``, ``method``, ``max_iter``, ...);
    rows are independent samples, so any subset of them (a decimation) is a valid training set.
    """
    features = np.asarray(features, dtype=float)
    if features.ndim != 2 or features.shape[1] != len(FEATURE_NAMES):
        raise ValueError(f"features must have shape (N, {len(FEATURE_NAMES)}) ({', '.join(FEATURE_NAMES)}), "
                         f"got {features.shape}")
    for key in ("input_lags", "output_lags", "input_delay"):
        if key in narx_params:
            raise ValueError(f"{key} is fixed by the physical regressor (lags 1, delay 0, no output lags)")
    net = NARX(input_lags=1, output_lags=0, input_delay=0, **narx_params)
    return net.fit(features, targets, input_names=FEATURE_NAMES, output_names=output_names,
                   input_units=FEATURE_UNITS, output_units=output_units)


def fold(feature_net: NARX, layout: MotionLayout) -> NARX:
    """The network of ``feature_net`` (trained on the physical regressor) as a NARX on the layout's lags.

    The channel scaling of the folded model is the feature model's pose (and velocity) scaling, so that
    the ONNX export subtracts a pose offset before it multiplies (float32 accuracy).
    """
    d = feature_net.to_dict()
    spec = layout.spec
    f_off, f_sc = np.asarray(d["input_offset"], float), np.asarray(d["input_scale"], float)
    if f_off.size != len(FEATURE_NAMES):
        raise ValueError(f"feature_net must have the {len(FEATURE_NAMES)} physical channels, got {f_off.size}")
    ch_off = f_off[: layout.n_channels].copy()
    ch_sc = f_sc[: layout.n_channels].copy()
    x_off, x_sc = spec.feature_affine(ch_off, ch_sc, np.zeros(N_LEGS), np.ones(N_LEGS))
    A = layout.feature_map()
    W1 = np.asarray(d["W1"], float)
    G = W1 / f_sc                                   # W1 D_f^-1
    out = dict(d)
    out.update(input_lags=list(layout.input_lags), input_delay=[0] * layout.n_channels,
               output_lags=[0] * N_LEGS, input_names=list(layout.channel_names),
               input_units=list(layout.channel_units), input_offset=ch_off, input_scale=ch_sc,
               W1=(G @ A) * x_sc, b1=np.asarray(d["b1"], float) + G @ (A @ x_off - f_off))
    hp = dict(d.get("hyperparameters") or {})
    hp.update(input_lags=list(layout.input_lags), input_delay=[0] * layout.n_channels, output_lags=[0] * N_LEGS)
    out["hyperparameters"] = hp
    return NARX.from_dict(out)


class PhysicalNarx:
    """An inverse-dynamics NARX trained on the physical regressor of a :class:`~symbolic.pgk6.hybrid.MotionLayout`.

    Parameters
    ----------
    layout : MotionLayout
        Channels and lags (e.g. ``MotionLayout(0.01, pose_lags=4)``: pose lags ``k .. k-3``).
    **narx_params
        Passed to :class:`~cosim.identification.narx.NARX` (``hidden``, ``method``, ``max_iter``,
        ``random_state``, ...).

    Attributes
    ----------
    feature_model_ : NARX
        The trained network on ``[pose, vel, acc]`` (18 channels, a static map).
    model_ : NARX
        The same network folded onto the layout's lags (:func:`fold`): the drop-in model.

    Examples
    --------
    >>> from symbolic.pgk6.hybrid import MotionLayout
    >>> t = 0.01 * np.arange(400)
    >>> U = np.column_stack([np.sin(0.5 * t + j) for j in range(6)])
    >>> Qm = np.column_stack([U[:, j] + 0.1 * np.cos(0.5 * t + j) for j in range(6)])   # pose plus 0.2 vel
    >>> net = PhysicalNarx(MotionLayout(0.01, pose_lags=3), hidden=3, method="lm", max_iter=20,
    ...                    random_state=0).fit(U, Qm)
    >>> X = net.layout.motion(U)
    >>> bool(np.allclose(net.model_.predict(U, Qm), net.feature_model_.predict(np.hstack(X), Qm[2:]), atol=1e-9))
    True
    """

    def __init__(self, layout: MotionLayout, **narx_params):
        self.layout = layout
        self.narx_params = narx_params

    def fit(self, U, Qm, *, rows=None) -> "PhysicalNarx":
        """Fit on channel series ``U`` (N, n_channels: pose [, vel]) and the motor forces ``Qm`` (N, 6) [N], or on
        lists of such segments (:func:`features_and_targets`).

        ``rows`` (a slice or index array into the stacked regressor rows) trains on a subset.
        """
        if not isinstance(self.layout, MotionLayout):
            raise ValueError(f"layout must be a MotionLayout, got {type(self.layout).__name__}")
        F, T = features_and_targets(self.layout, U, Qm)
        if rows is not None:
            F, T = F[rows], T[rows]
        self.feature_model_ = fit_feature_narx(F, T, **self.narx_params)
        self.model_ = fold(self.feature_model_, self.layout)
        return self

    def predict(self, U) -> np.ndarray:
        """Motor forces (N - k0, 6) [N] for the channel series ``U``, aligned with ``U[k0:]``."""
        if not hasattr(self, "model_"):
            raise ValueError("this PhysicalNarx is not fitted yet: call fit first")
        U = np.asarray(U, dtype=float)
        return self.model_.predict(U, np.zeros((len(U), N_LEGS)))


def features_and_targets(layout: MotionLayout, U, Qm) -> tuple[np.ndarray, np.ndarray]:
    """The physical regressor ``[pose, vel, acc]`` (N - k0, 18) of ``U`` and the targets ``Qm[k0:]``.

    ``U`` and ``Qm`` may also be lists of segments (separate runs): each gets its own regressor rows (no row spans
    two segments), stacked in order.
    """
    if isinstance(U, (list, tuple)):
        if not isinstance(Qm, (list, tuple)) or len(Qm) != len(U) or not U:
            raise ValueError(f"U and Qm must be lists of the same number (>= 1) of segments, got {len(U)} and "
                             f"{len(Qm) if isinstance(Qm, (list, tuple)) else 'an array'}")
        parts = [features_and_targets(layout, u, q) for u, q in zip(U, Qm)]
        return np.vstack([p[0] for p in parts]), np.vstack([p[1] for p in parts])
    U = np.asarray(U, dtype=float)
    Qm = np.asarray(Qm, dtype=float)
    if Qm.shape != (len(U), N_LEGS):
        raise ValueError(f"Qm must have shape ({len(U)}, {N_LEGS}) (one row per channel sample), got {Qm.shape}")
    pose, vel, acc = layout.motion(U)
    return np.hstack([pose, vel, acc]), Qm[layout.max_lag:]
