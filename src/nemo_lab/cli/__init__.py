"""The command line: ``nemo-lab COMMAND key=value ...`` (``main``) and each command's settings."""
