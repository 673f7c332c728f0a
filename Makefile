# Two commands on a fresh machine:  make demo  /  make test
# Each creates (or reuses) .venv, installs what is needed, then runs.
PY      ?= python3
VENV    ?= .venv
BIN     := $(VENV)/bin
TORCH   ?= torch==2.13.0
STAMP   := $(VENV)/.installed
MITSUBA := $(VENV)/.installed-mitsuba

.PHONY: demo test test-fast lint install bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	# Install the pinned CPU torch first so no dependency range can pull a CUDA build.
	$(BIN)/python -c "import torch" 2>/dev/null || $(BIN)/python -m pip install -q "$(TORCH)"
	$(BIN)/python -m pip install -q -e ".[dev,ray,mesh,view]"
	touch $(STAMP)

# The optional independent renderer (Mitsuba 3) for its tests; where it cannot install, they skip.
$(MITSUBA): $(STAMP)
	$(BIN)/python -m pip install -q -e ".[dev,mitsuba]" && touch $(MITSUBA) || echo "mitsuba not installed: its tests skip"

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/lumimvs demo --out out/demo

# Two workers (pytest-xdist), each test file on one of them, so that a file's fixtures are built once.
test: $(STAMP) $(MITSUBA)
	$(BIN)/python -m pytest -q -n 2 --dist loadfile --durations=30

# The edit-test loop: everything but the runs marked slow.
test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -n 2 --dist loadfile -m "not slow"

lint: $(STAMP)
	$(BIN)/ruff check lumimvs tests benchmarks

bench: $(STAMP)
	$(BIN)/python benchmarks/render_throughput.py --quick

clean:
	rm -rf $(VENV) out
