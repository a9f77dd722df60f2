# nemo_lab: one target a job. `make install` then `make test`.
PYTHON ?= python
TORCH ?= torch==2.13.0
ARGS ?=

.PHONY: install test test-all train lint clean

install:  ## torch first (the CPU build on disk by default; override TORCH=... for GPU), then the package
	$(PYTHON) -m pip install "$(TORCH)"
	$(PYTHON) -m pip install -e ".[dev]"

test:  ## fast suite (well under 10 minutes on 2 cores)
	$(PYTHON) -m pytest -q

test-all:  ## fast suite plus slow end-to-end checks
	$(PYTHON) -m pytest -q -m "slow or not slow"

train:  ## full NEMO (RNN-AE) on the default synthetic world; pass overrides with ARGS="..."
	$(PYTHON) -m nemo_lab +experiment=rnn_ae $(ARGS)

lint:
	$(PYTHON) -m ruff check src tests
	$(PYTHON) -m ruff format --check src tests

clean:
	rm -rf outputs multirun .pytest_cache build src/*.egg-info
	find . -name __pycache__ -type d -prune -exec rm -rf {} +
