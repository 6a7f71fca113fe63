"""The toolkit's own FMUs as :class:`~fmus.model.FmuModel` objects: ``PGK6_*``, ``PAM2_Plant``, ``NARX_<name>`` and
``HYBRID_<name>``."""
