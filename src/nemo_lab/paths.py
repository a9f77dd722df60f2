"""Where the project's Hydra configs live (``conf/`` at the repository root)."""

from pathlib import Path

CONFIG_DIR = Path(__file__).resolve().parents[2] / "conf"
