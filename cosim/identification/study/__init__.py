"""The 6-PGK paper's parameter-selection study (section 3.2): the algorithm on Dask and its report."""
