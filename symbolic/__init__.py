"""Models as named ``casadi.Function`` objects: the 6-PGK parallel robot, the 2-axis PAM arm, NARX networks.

This package is pure: it writes no file and starts no process (it only reads the parameter TOML
files, :mod:`symbolic.parameter_files`). Numbers come from an evaluator
backend (:mod:`symbolic.evaluation`): the generated, compiled C of :mod:`fmus.codegen` when it is
installed, found through an entry point so that ``symbolic`` never imports ``fmus``.

- :mod:`symbolic.conventions`, :mod:`symbolic.units`, :mod:`symbolic.errors`: the one vocabulary of poses,
  signs, units and errors;
- :mod:`symbolic.integrators`: the one RK4;
- :mod:`symbolic.pgk6`: the 6-PGK robot (parameters, kinematics, dynamics, trajectories, ``Robot``);
- :mod:`symbolic.pam2`: the 2-axis PAM arm of seed 001;
- :mod:`symbolic.narx`: the NARX regressor layout and the trained network as Functions.
"""

__all__: list[str] = []
