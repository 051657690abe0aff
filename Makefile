# Two commands do all the set-up on a fresh machine: `make demo` and `make test`.
# Both create or refresh the local virtual environment .venv when pyproject.toml changes.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
OUT    ?= out
JOBS   ?= 2

.PHONY: demo demo-offline test test-quick lint typecheck bench clean venv

venv: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[all,dev]'
	touch $(STAMP)

# The SITL loopback mission: simulator + 5 agents + ground station over MAVLink and Zenoh.
demo: $(STAMP)
	$(BIN)/swarm-gcs demo --env complex --seed 0 --block-every 15 --out $(OUT)/demo

# The same mission flown offline (direct function calls), and the formation on the
# scripted path (fig. 19-21).
demo-offline: $(STAMP)
	$(BIN)/swarm-gcs formation --out $(OUT)/formation --mode both
	$(BIN)/swarm-gcs formation --env complex --seed 0 --dynamic --mode both --out $(OUT)/mission

lint: $(STAMP)
	$(BIN)/ruff check .

typecheck: $(STAMP)
	$(BIN)/mypy

test: lint typecheck
	$(BIN)/python -m pytest -n $(JOBS) --dist worksteal

test-quick: lint typecheck
	$(BIN)/python -m pytest -n $(JOBS) --dist worksteal -m "not slow"

bench: $(STAMP)
	$(BIN)/swarm-gcs bench control

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache .mypy_cache .ruff_cache
