"""Files of the toolkit: the one CSV / NPZ dialect, trajectory files, output folders and figures."""
