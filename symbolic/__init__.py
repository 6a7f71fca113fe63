"""Models as named ``casadi.Function`` objects: the 6-PGK parallel robot, the 2-axis PAM arm, NARX networks.

This package is pure: building a model writes no file. The one build step that does
(C code generation and compilation, cached by content hash) is :mod:`symbolic.compiled`.
"""

__all__: list[str] = []
