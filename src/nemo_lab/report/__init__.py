"""Run folders -> the paper's tables: the paper's numbers and claims as data (paper), and the
tables, figures and claims check written from runs."""
