"""The named casadi Functions that every 6-PGK dynamics formulation provides: their names, inputs and outputs.

:mod:`symbolic.pgk6.dynamics` (Newton-Euler / virtual work, the generated model) and
:mod:`symbolic.pgk6.lagrange` (eqs. (3)-(4), the independent reference) derive the expressions in two
independent ways; this module packs them into the same Function table, so that the robot, the FMUs and
the tests address either by the same names.
"""

from __future__ import annotations

import casadi as ca

__all__ = ["DYNAMICS_FUNCTIONS", "dynamics_table"]

#: Function name -> (input names, output names).
DYNAMICS_FUNCTIONS = {
    "mass_matrix": (("pose", "payload_mass"), ("M",)),
    "energy": (("pose", "vel", "payload_mass"), ("T", "V")),
    "generalized_forces": (("pose", "vel", "acc", "payload_mass"), ("Q",)),
    "inverse_dynamics": (("pose", "vel", "acc", "payload_mass", "viscous", "coulomb"), ("Qm",)),
    "forward_dynamics": (("pose", "vel", "Qm", "payload_mass", "viscous", "coulomb"), ("acc",)),
}


def dynamics_table(symbols: dict, outputs: dict, *, cse: bool = True) -> dict[str, ca.Function]:
    """The Functions of :data:`DYNAMICS_FUNCTIONS` from the formulation's symbols and expressions.

    Parameters
    ----------
    symbols : dict
        Input name -> casadi symbol (``pose``, ``vel``, ``acc``, ``Qm``, ``payload_mass``, ``viscous``, ``coulomb``).
    outputs : dict
        Output name -> expression (``M``, ``T``, ``V``, ``Q``, ``Qm``, ``acc``).
    cse : bool
        CasADi's common-subexpression elimination.
    """
    opts = {"cse": cse}
    return {name: ca.Function(name, [symbols[i] for i in ins], [outputs[o] for o in outs], list(ins), list(outs), opts)
            for name, (ins, outs) in DYNAMICS_FUNCTIONS.items()}
