# Two commands are all a user needs: `make demo` and `make test`. Both create .venv when missing.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test test-slow test-all lint bench constraints clean venv

$(STAMP): pyproject.toml constraints.txt
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -c constraints.txt -e '.[dev,cluster]'
	@touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(BIN)/hapctl demo

# Lint, type checks and every test but the thorough cases marked slow, on two workers
# (pytest-xdist; a module's tests share one worker, so its fixtures run once; 5 min on 2 cores:
# CONVENTIONS.md). A plain `pytest` runs them one at a time.
test: $(STAMP) lint
	$(BIN)/python -m pytest -q -n 2 --dist loadscope -m "not slow"

# The thorough cases (notebooks, virtual-rig runs, studies on Ray, crash loops; 9-14 min), one
# at a time: the virtual-rig runs keep real time (CONVENTIONS.md). CI runs them after `make test`.
test-slow: $(STAMP)
	$(BIN)/python -m pytest -q -m slow

test-all: test test-slow

lint: $(STAMP)
	$(BIN)/ruff check hapctl sim rig opt wire tests
	$(BIN)/mypy

bench: $(STAMP)
	$(BIN)/hapctl bench model --json
	OMP_NUM_THREADS=1 $(BIN)/hapctl bench plan --json
	$(BIN)/hapctl bench sim --json
	$(BIN)/hapctl bench align --json

# Re-pin constraints.txt from the current environment (after a deliberate upgrade, with tests green).
constraints: $(STAMP)
	@{ echo "# Versions the test suite passed with (pip freeze of \`make venv\`). Regenerate: make constraints"; \
	   echo "# opencv-python-headless 5.x: AprilTag corner order is checked by tests/rig/test_apriltag_corners.py"; \
	   echo "torch==2.13.0"; \
	   $(BIN)/python -m pip freeze --exclude-editable | grep -v -E '^(torch==|hapctl)'; } > constraints.txt

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache .mypy_cache build *.egg-info
