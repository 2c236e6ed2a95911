# The two commands a new user needs: `make demo` and `make test`.
VENV ?= .venv
PYTHON := $(VENV)/bin/python
OUT ?= results

.PHONY: install test test-fast demo benchmarks docs clean

install:
	@bash scripts/install.sh

# Two pytest workers (the machine's two cores); an idle worker takes tests from the other's queue
# (measured: 578 s against 608 s with whole files per worker and 14.5 minutes serially; about 9-10 minutes).
test: install
	$(PYTHON) -m pytest -q --durations=25 -n 2 --dist worksteal tests

# Everything but the tests marked slow (long case-study runs, the flexible and gradient tutorials, the
# API build, checks of more than about 2 s each): under 5 minutes on 2 cores.
test-fast: install
	$(PYTHON) -m pytest -q -m "not slow" tests

demo: install
	$(PYTHON) case_studies/rigid_scara_time_optimal.py --demo --out $(OUT)/rigid_scara_demo

benchmarks: install
	$(PYTHON) benchmarks/collocation_scaling.py

# The API reference from the docstrings; -W: a docstring Sphinx cannot read fails the build.
docs: install
	$(PYTHON) -m sphinx -W --keep-going -b html docs/api docs/api/_build/html
	@echo "open docs/api/_build/html/index.html"

clean:
	rm -rf $(OUT) .pytest_cache
