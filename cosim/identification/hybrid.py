"""The grey-box inverse model of the 6-PGK: nominal physics (eqs. (1)-(4)) plus a NARX residual, trained on data,
saved, and exported as one generated-C FMU that drops in where a pure NARX does.

``Qm_hat = Qm_model(pose, vel, acc; payload) + r(pose, vel, acc)``: the motion is the one the regressor's lags
carry (:class:`symbolic.pgk6.hybrid.MotionLayout`: backward differences of the pose lags, or the measured
velocity), ``Qm_model`` is the nominal robot's inverse dynamics and ``r`` a static network on the physical
regressor, trained (:func:`cosim.identification.physical.fit_feature_narx`) on ``Qm - Qm_model``: what the
nominal model gets wrong about the actual plant (a heavier payload, friction, the lag of the differences).

The model dict and its streaming step are pure (:mod:`symbolic.pgk6.hybrid`); :func:`HybridModel.export_fmus`
builds ``HYBRID_<name>`` (:mod:`fmus.models.hybrid`), whose payload is a tunable parameter of its physics.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from cosim.identification.narx import NARX
from cosim.identification.physical import features_and_targets, fit_feature_narx
from cosim.io import atomic_write_bytes
from symbolic.conventions import N_LEGS
from symbolic.pgk6.hybrid import HYBRID_FORMAT, HYBRID_VERSION, MotionLayout, robot_fingerprint, validate_hybrid

__all__ = ["HybridModel"]


class HybridModel:
    """Nominal 6-PGK inverse dynamics plus a NARX residual (scikit-learn style: ``fit`` returns ``self``).

    Parameters
    ----------
    robot : symbolic.pgk6.Robot
        The nominal robot whose inverse dynamics is the physics part.
    layout : MotionLayout
        The channels (pose, and the measured velocity if any), their lags and the sampling time.
    payload_mass : float, optional
        Payload [kg] of the physics part; the robot's by default.
    **narx_params
        The residual network's :class:`~cosim.identification.narx.NARX` arguments (``hidden``, ``method``,
        ``max_iter``, ``random_state``, ...).

    Attributes
    ----------
    residual_ : NARX
        The residual network on the 18 physical channels ``pose, vel, acc`` (a static map).

    Examples
    --------
    A plant 1.5 kg heavier than the model: the residual learns the difference, and the hybrid model predicts the
    heavier plant's forces much better than the nominal physics alone:

    >>> from symbolic.pgk6 import Robot, paper_trajectories
    >>> robot = Robot.default()
    >>> tr = paper_trajectories(robot)[2]
    >>> Qm = robot.inverse_dynamics(tr.pose, tr.vel, tr.acc, payload_mass=3.5)
    >>> hyb = HybridModel(robot, MotionLayout(0.01, 4), hidden=3, method="lm", max_iter=30, random_state=0)
    >>> hyb = hyb.fit(tr.pose, Qm)
    >>> err = lambda est: float(np.sqrt(np.mean((Qm[3:] - est) ** 2)))
    >>> bool(err(hyb.predict(tr.pose)) < 0.05 * err(hyb.physics(tr.pose)))
    True
    """

    def __init__(self, robot, layout: MotionLayout, *, payload_mass: float | None = None, **narx_params):
        self.robot = robot
        self.layout = layout
        self.payload_mass = payload_mass
        self.narx_params = narx_params

    @property
    def payload_mass_(self) -> float:
        """The physics part's payload [kg]."""
        mp = self.robot.params.payload_mass if self.payload_mass is None else self.payload_mass
        if not (np.isfinite(mp) and mp >= 0):
            raise ValueError(f"payload_mass must be a mass >= 0 kg, got {mp!r}")
        return float(mp)

    # ------------------------------------------------------------------ the two parts
    def physics(self, U) -> np.ndarray:
        """The nominal model's motor forces (N - k0, 6) [N] at the motion the channels ``U`` carry."""
        pose, vel, acc = self.layout.motion(U)
        return self.robot.inverse_dynamics(pose, vel, acc, payload_mass=self.payload_mass_)

    def physics_of(self, features) -> np.ndarray:
        """The nominal model's motor forces at physical regressor rows ``[pose, vel, acc]`` (N, 18)."""
        F = np.atleast_2d(np.asarray(features, dtype=float))
        return self.robot.inverse_dynamics(F[:, :6], F[:, 6:12], F[:, 12:], payload_mass=self.payload_mass_)

    def residual(self, U) -> np.ndarray:
        """The residual network's correction (N - k0, 6) [N]."""
        self._check_fitted()
        F, _ = features_and_targets(self.layout, U, np.zeros((len(U), N_LEGS)))
        return self.residual_.predict(F, np.zeros((len(F), N_LEGS)))

    # ------------------------------------------------------------------ estimator
    def fit(self, U, Qm, *, rows=None) -> "HybridModel":
        """Fit the residual on channel series ``U`` (N, n_channels) and measured motor forces ``Qm`` (N, 6) [N], or
        on lists of such segments (:func:`cosim.identification.physical.features_and_targets`).

        ``rows`` (slice or index array into the stacked regressor rows) trains on a subset.
        """
        if not isinstance(self.layout, MotionLayout):
            raise ValueError(f"layout must be a MotionLayout, got {type(self.layout).__name__}")
        F, T = features_and_targets(self.layout, U, Qm)
        R = T - self.physics_of(F)
        if rows is not None:
            F, R = F[rows], R[rows]
        self.residual_ = fit_feature_narx(F, R, **self.narx_params)
        return self

    def predict(self, U) -> np.ndarray:
        """Motor forces (N - k0, 6) [N] for the channel series ``U``, aligned with ``U[k0:]``."""
        return self.physics(U) + self.residual(U)

    def _check_fitted(self):
        if not hasattr(self, "residual_"):
            raise ValueError("this HybridModel is not fitted yet: call fit or HybridModel.from_dict first")

    # ------------------------------------------------------------------ persistence
    def to_dict(self) -> dict:
        """The hybrid model dict of :mod:`symbolic.pgk6.hybrid` (JSON types)."""
        self._check_fitted()
        res = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in self.residual_.to_dict().items()}
        return {"format": HYBRID_FORMAT, "version": HYBRID_VERSION, **self.layout.to_dict(),
                "payload_mass": self.payload_mass_,
                "robot": {"name": self.robot.params.name, "fingerprint": robot_fingerprint(self.robot.params)},
                "residual": res}

    @classmethod
    def from_dict(cls, d: dict, robot, *, source=None) -> "HybridModel":
        """Rebuild a fitted model; ``robot`` must be the one it was made for (checked by fingerprint)."""
        layout, residual = validate_hybrid(d, params=robot.params, source=source)
        model = cls(robot, layout, payload_mass=float(d["payload_mass"]))
        model.residual_ = NARX.from_dict(residual, source=source)
        return model

    def save(self, path) -> Path:
        """Write the model dict as JSON, all or nothing; returns the path."""
        path = Path(path)
        if path.suffix != ".json":
            raise ValueError(f"a hybrid model file must end in .json, got {path.name!r}")
        return atomic_write_bytes(path, json.dumps(self.to_dict(), indent=1).encode("utf-8"))

    @classmethod
    def load(cls, path, robot) -> "HybridModel":
        """Read a model written by :meth:`save` for ``robot``."""
        path = Path(path)
        try:
            d = json.loads(path.read_text(encoding="utf-8"))
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path} is not valid JSON: {exc}") from None
        return cls.from_dict(d, robot, source=path)

    # ------------------------------------------------------------------ export
    def export_fmus(self, name: str, *, fmi_versions=(2,), out_dir=None) -> dict:
        """Build ``HYBRID_<name>`` (physics + network in one generated-C FMU) for each FMI version.

        Returns ``{"HYBRID_<name>_fmi<v>": Path}`` (cached by content hash; copied to ``out_dir`` if given).
        """
        from fmus.models.hybrid import build_hybrid_fmus

        return build_hybrid_fmus(self.robot, self.to_dict(), name, fmi_versions=fmi_versions, out_dir=out_dir)
