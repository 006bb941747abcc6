# Two commands do all the set-up on a fresh machine: `make train` and `make test`.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
# JAX's persistent compilation cache: MJX compiles once per shape per machine.
export JAX_COMPILATION_CACHE_DIR ?= $(CURDIR)/.cache/jax
export PYTHONUNBUFFERED := 1
# XLA CPU: the multithreaded Eigen pool can wedge on large vmapped programs (jaxsetup.py).
export XLA_FLAGS ?= --xla_cpu_multi_thread_eigen=false

.PHONY: install train test clean

install: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]'
	touch $(STAMP)

# Until the trainer lands: stand, push from behind with 1.2 N s, recover with the hand-tuned
# table, report (the bare walk falls at this impulse).
train: $(STAMP)
	$(PY) experiments/push_demo.py --seconds 2 --impulse-ns 1.2 --recovery default

test: $(STAMP)
	$(PY) -m pytest -q tests

clean:
	rm -rf $(VENV) .cache
