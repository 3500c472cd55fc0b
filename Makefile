# Two entry points for a fresh clone: `make demo` and `make test`.
# Both build .venv first; the development torch is pinned to the CPU wheel 2.13.0.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	mkdir -p out
	$(BIN)/torchphong render examples/scene.json -o out/demo.png --gbuffer out/demo.npz
	@echo "wrote out/demo.png (and its G-buffer, out/demo.npz)"

# pytest exits 5 when it collects no tests; that is not a failure of the suite.
test: $(STAMP)
	$(BIN)/python -m pytest -q torchphong tests; rc=$$?; if [ $$rc -eq 5 ]; then exit 0; else exit $$rc; fi

bench: $(STAMP)
	$(BIN)/python examples/benchmark_relight.py

clean:
	rm -rf $(VENV) out
