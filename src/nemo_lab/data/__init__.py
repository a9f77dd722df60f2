"""Data: source adapters -> canonical ``Recording`` -> windows -> batches."""
