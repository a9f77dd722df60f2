"""``nemo-lab bench``: speed figures, each beside its baseline measured in the same run
(``command`` prints and writes them; ``rows`` builds what is measured exactly as training does:
from the package's configs, through ``run.build``)."""
