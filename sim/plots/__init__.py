"""Matplotlib figures (Agg, PNG files): the paper's and the dataset's. Only this subpackage
imports matplotlib."""
