"""The runtime: co-simulation master, blocks, SSP, NARX identification, control, scenarios and the CLI."""

__all__: list[str] = []
