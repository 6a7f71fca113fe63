"""An inverse model of the 6-PGK in the loop that keeps identifying on-line: the feedforward of the reference motion
(a NARX network, or nominal physics plus a NARX residual) learning from the measured motion and the applied forces.

At each of its samples ``k`` (every ``rate`` base steps) :class:`InverseModelBlock`

1. *estimates* the feedforward of the reference: the physical regressor ``f_ref = [pose, vel, acc]`` that the
   reference channels' lags carry (:class:`symbolic.pgk6.hybrid.MotionLayout`), and
   ``y_hat = net(f_ref)`` (``+ Qm_model(f_ref)`` for the hybrid model);
2. *identifies*, when it learns: the same regressor of the measured channels, ``f_meas``, and the applied motor
   forces ``y(k)`` make one sample of the 6-PGK paper's estimation-and-identification algorithm (estimate, then
   one back-propagation step with learning rate ``gamma``; :class:`cosim.identification.online.OnlineLearner`,
   generated C) on the target ``y`` (or ``y - Qm_model(f_meas)`` for the hybrid model).

The network is static on the physical regressor (:func:`cosim.identification.physical.fit_feature_narx`), so the
on-line updates act on well-scaled inputs; a batch-trained network (Levenberg-Marquardt on excitation data)
continues learning from where it stands, and a fresh one (random initial weights, scaling from declared
ranges) is the paper's on-line identification from scratch. ``learn_from="reference"`` identifies from the
reference channels instead of the measured ones (noise-free regressors: the measured motion differs from the
reference by the tracking error).
"""

from __future__ import annotations

import numpy as np

from cosim.identification import fann
from cosim.identification.narx import NARX
from cosim.identification.onnx import DelayLine
from cosim.runtime.blocks import Block, Port, Status
from symbolic.conventions import N_LEGS, POSE_UNITS, VEL_UNITS
from symbolic.pgk6.hybrid import FEATURE_NAMES, MotionLayout

__all__ = ["InverseModelBlock", "LEARN_FROM"]

LEARN_FROM = ("measured", "reference")
_N_F = len(FEATURE_NAMES)


class InverseModelBlock(Block):
    """A NARX (or hybrid) inverse model fed by the reference, learning on-line in the loop.

    Parameters
    ----------
    name : str
    layout : MotionLayout
        Channels (pose, and velocity with a velocity channel), their lags and the sampling time; ``rate`` base
        steps must span ``layout.sample_time``.
    network : NARX, optional
        A fitted static network on the 18 physical channels. ``None``: a fresh one of ``hidden`` neurons, initial
        weights from ``random_state``, scaled by ``feature_range`` and ``output_range``.
    physics : (robot, payload_mass), optional
        Makes it the hybrid model: the nominal robot's inverse dynamics at ``payload_mass`` [kg] plus the network.
    learning_rate : float
        ``gamma`` of the on-line updates; 0 freezes the network (no learning inputs then).
    learn_from : {"measured", "reference"}
        The channels the identification regressor is built from.
    rate : int
        Base steps per sample.
    u0 : array_like (n_channels,), optional
        The channel sample before the start (the start of the trajectory, at rest); zeros by default.
    hidden, random_state, feature_range, output_range
        Of a fresh network: neurons, seed, and ``(low, high)`` of the 18 physical channels and of the 6 outputs
        (mapped to [-1, 1]).
    activation : {"tanh", "rbf"}
        Of a fresh network.

    Ports
    -----
    inputs ``pose_ref`` (and ``vel_ref`` with a velocity channel): the reference channels; when learning,
    ``pose_meas`` (and ``vel_meas``): the measured ones, and ``y``: the applied motor forces (N). Output ``y_hat``
    (N), directly fed through from the reference channels.

    Attributes
    ----------
    estimates_, targets_ : ndarray (n, 6)
        The on-line estimates (before each update) and their targets, over every run, in N.
    """

    def __init__(self, name: str, layout: MotionLayout, *, network: NARX | None = None, physics=None,
                 learning_rate: float = 0.0, learn_from: str = "measured", rate: int = 1, u0=None, hidden: int = 7,
                 random_state=0, feature_range=None, output_range=None, activation: str = "tanh"):
        if not isinstance(layout, MotionLayout):
            raise ValueError(f"block {name!r}: layout must be a MotionLayout, got {type(layout).__name__}")
        if learn_from not in LEARN_FROM:
            raise ValueError(f"block {name!r}: learn_from must be one of {LEARN_FROM}, got {learn_from!r}")
        if not (np.isfinite(learning_rate) and learning_rate >= 0):
            raise ValueError(f"block {name!r}: learning_rate must be >= 0, got {learning_rate!r}")
        n_c = layout.n_channels
        self.learns = learning_rate > 0
        vel = layout.has_velocity
        ins = [Port("pose_ref", 6, POSE_UNITS)] + ([Port("vel_ref", 6, VEL_UNITS)] if vel else [])
        if self.learns:
            ins += [Port("pose_meas", 6, POSE_UNITS)] + ([Port("vel_meas", 6, VEL_UNITS)] if vel else [])
            ins += [Port("y", N_LEGS, "N")]
        ft = {"y_hat": ["pose_ref", "vel_ref"] if vel else ["pose_ref"]}
        super().__init__(name, ins, [Port("y_hat", N_LEGS, "N")], feedthrough=ft, rate=rate)
        self.samples_inputs = True
        self.layout, self.learning_rate, self.learn_from = layout, float(learning_rate), learn_from
        self.physics = physics
        self.u0 = np.zeros(n_c) if u0 is None else np.asarray(u0, dtype=float).reshape(-1)
        if self.u0.shape != (n_c,):
            raise ValueError(f"block {name!r}: u0 must have {n_c} values ({', '.join(layout.channel_names)}), "
                             f"got {self.u0.shape}")
        self._A = layout.feature_map()
        spec = layout.spec
        self._ref, self._meas = DelayLine(spec), DelayLine(spec)
        self._zero_y = np.zeros(N_LEGS)
        self._estimator, self._off, self._sc, self._own_scaling = self._network(
            network, hidden, random_state, feature_range, output_range, activation)
        self.activation = self._estimator.activation
        self._weights = {k: np.array(v, dtype=float) for k, v in self._estimator.weights_.items()} \
            if hasattr(self._estimator, "weights_") else None
        self._learner = None
        self._est: list[np.ndarray] = []
        self._tgt: list[np.ndarray] = []

    # ------------------------------------------------------------------ set-up
    def _network(self, network, hidden, random_state, feature_range, output_range, activation):
        if network is not None:
            d = network.to_dict()
            if len(d["input_offset"]) != _N_F or list(d["input_lags"]) != [1] * _N_F or any(d["output_lags"]):
                raise ValueError(f"block {self.name!r}: network must be a static NARX on the {_N_F} physical "
                                 f"channels (fit_feature_narx), got input lags {d['input_lags']}")
            hp = dict(d.get("hyperparameters") or {})
            hp.update(method="online", learning_rate=self.learning_rate if self.learns else 0.25,
                      training="series-parallel")
            d["hyperparameters"] = hp
            est = NARX.from_dict(d)
            off = np.concatenate([est.input_offset_, est.output_offset_])
            sc = np.concatenate([est.input_scale_, est.output_scale_])
            return est, off, sc, False
        if feature_range is None or output_range is None:
            raise ValueError(f"block {self.name!r}: a fresh network needs feature_range and output_range")
        (flo, fhi), (ylo, yhi) = ((np.asarray(a, float).ravel() for a in r) for r in (feature_range, output_range))
        if flo.shape != (_N_F,) or fhi.shape != (_N_F,) or ylo.shape != (N_LEGS,) or yhi.shape != (N_LEGS,) \
                or np.any(fhi <= flo) or np.any(yhi <= ylo):
            raise ValueError(f"block {self.name!r}: feature_range must be ({_N_F} lows, {_N_F} highs) and "
                             f"output_range ({N_LEGS} lows, {N_LEGS} highs) with high > low")
        est = NARX(input_lags=1, output_lags=0, input_delay=0, hidden=hidden, activation=activation, method="online",
                   learning_rate=self.learning_rate if self.learns else 0.25, scaling="none",
                   random_state=random_state)
        lo, hi = np.concatenate([flo, ylo]), np.concatenate([fhi, yhi])
        if not self.learns:  # a frozen fresh network: set up its weights without a learner
            est.start_online(_N_F, N_LEGS)
        return est, (hi + lo) / 2, (hi - lo) / 2, True

    def setup(self, t0, h, n_steps):
        # the network and the record of estimates carry over from run to run; the delay lines start at rest
        self._reset_inputs()
        self._ref.reset(self.u0, self._zero_y)
        self._meas.reset(self.u0, self._zero_y)
        n_c = self.layout.n_channels
        self._u_ref = self.u[:n_c]
        self._u_meas = self.u[n_c:2 * n_c]
        self._y_in = self.u[2 * n_c:]
        if self.learns and self._learner is None:
            from cosim.identification.online import OnlineLearner

            # a fresh network works in the declared scaling, a fitted one in its own
            scaling = {"offset": self._off, "scale": self._sc} if self._own_scaling else {}
            self._learner = OnlineLearner(self._estimator, _N_F, N_LEGS, capacity=256, **scaling)
        if self._weights is None and self._learner is not None:
            self._weights = self._learner.weights()
        self._sample = np.empty(_N_F + N_LEGS)
        self.evaluate(t0)

    # ------------------------------------------------------------------ the model
    def _features(self, line: DelayLine) -> np.ndarray:
        return self._A @ line.regressor()

    def _physics(self, f) -> np.ndarray:
        robot, mp = self.physics
        return robot.inverse_dynamics(f[:6], f[6:12], f[12:], payload_mass=mp)

    def _net(self, f) -> np.ndarray:
        xs = (f - self._off[:_N_F]) / self._sc[:_N_F]
        ys = fann.forward(self._weights, xs[None, :], self.activation)[0]
        return self._off[_N_F:] + self._sc[_N_F:] * ys

    def predict_features(self, f) -> np.ndarray:
        """The model's motor forces [N] at one physical regressor row ``f`` (18,) with the current weights."""
        f = np.asarray(f, dtype=float)
        out = self._net(f)
        return out + self._physics(f) if self.physics is not None else out

    def evaluate(self, t):
        self._ref.set_input(self._u_ref)
        self.y[:] = self.predict_features(self._features(self._ref))

    def step(self, t, h):
        if self.learns:
            src = self._ref if self.learn_from == "reference" else self._meas
            if src is self._meas:
                self._meas.set_input(self._u_meas)
            f = self._features(src)
            target = self._y_in - self._physics(f) if self.physics is not None else self._y_in
            self._sample[:_N_F] = f
            self._sample[_N_F:] = target
            est = self._learner.learn(self._sample)
            if est is not None:  # the estimate of the applied force: the network's plus the physics (hybrid)
                self._est.append(est + (self._y_in - target))
                self._tgt.append(self._y_in.copy())
            self._weights = self._learner.weights()
            self._meas.push(self._u_meas, self._zero_y)
        self._ref.push(self._u_ref, self._zero_y)
        return Status.OK

    # ------------------------------------------------------------------ results
    @property
    def estimates_(self) -> np.ndarray:
        return np.array(self._est).reshape(-1, N_LEGS)

    @property
    def targets_(self) -> np.ndarray:
        return np.array(self._tgt).reshape(-1, N_LEGS)

    @property
    def diverged_(self) -> bool:
        return bool(self._learner is not None and self._learner.diverged)

    def network(self) -> NARX:
        """The current network as a fitted static NARX on the physical regressor (raw units)."""
        if self._learner is not None:
            self._learner.commit()
        d = self._estimator.to_dict()
        d.update(W1=self._weights["W1"], b1=self._weights["b1"], W2=self._weights["W2"], b2=self._weights["b2"],
                 input_offset=self._off[:_N_F], input_scale=self._sc[:_N_F], output_offset=self._off[_N_F:],
                 output_scale=self._sc[_N_F:])
        return NARX.from_dict(d)

    def close(self):
        if self._learner is not None and self._learner.n_pending:
            self._learner.commit()
