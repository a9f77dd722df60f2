"""The ground floor: errors, safe file reading and atomic writing, the one Gaussian, box and
path geometry, seeds, the run folder's names, the one config-to-object builder. Imports nothing
of nemo_lab above it."""
