"""``python -m nemo_lab.bench [--json F] [--quick] [key=value ...]``: the same as
``nemo-lab bench``."""

import sys

from nemo_lab.cli.main import dashed_to_settings, main

if __name__ == "__main__":
    raise SystemExit(main(["bench", *dashed_to_settings(sys.argv[1:])]))
