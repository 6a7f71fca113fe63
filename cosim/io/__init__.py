"""Files of the toolkit: the one CSV / NPZ dialect, sample periods of time columns, trajectory files,
all-or-nothing outputs, figures."""

from cosim.io.outputs import (atomic_output_dir, atomic_write_bytes, check_output_dir, jsonable, output_path,
                              relocate, write_json, write_markdown)
from cosim.io.plots import new_figure, save_figure
from cosim.io.sampling import sample_period
from cosim.io.tables import read_table, write_csv, write_npz

__all__ = ["read_table", "write_csv", "write_npz", "sample_period", "atomic_write_bytes", "atomic_output_dir",
           "check_output_dir", "output_path", "relocate", "write_json", "write_markdown", "jsonable", "new_figure",
           "save_figure"]
