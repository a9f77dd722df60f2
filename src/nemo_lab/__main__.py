"""``python -m nemo_lab experiment=rnn_ae``: train and test one row of the paper's tables;
``python -m nemo_lab COMMAND ...`` runs any other command (same as ``nemo-lab COMMAND``)."""

import sys

from nemo_lab.cli.main import COMMANDS, main, worker_command

if __name__ == "__main__":
    args = sys.argv[1:]
    named = bool(args) and (args[0] in COMMANDS or " ".join(args[:2]) in COMMANDS)
    raise SystemExit(main(args if named else [worker_command() or "train", *args]))
