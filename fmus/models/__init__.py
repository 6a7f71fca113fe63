"""The toolkit's own FMUs as :class:`~fmus.model.FmuModel` objects: ``PGK6_*``, ``PAM2_Plant`` and ``NARX_<name>``."""
