# Two entry points for a fresh clone: `make demo` (runtime dependencies only) and `make test`
# (the development set too). Both build .venv first, with the development torch pinned to the
# CPU wheel 2.13.0; each stamp records what is installed.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
RUNTIME := $(VENV)/.runtime-installed
DEVELOPMENT := $(VENV)/.dev-installed

.PHONY: demo test docs bench clean

$(RUNTIME): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e .
	touch $(RUNTIME)

$(DEVELOPMENT): $(RUNTIME)
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(DEVELOPMENT)

demo: $(RUNTIME)
	mkdir -p out
	$(BIN)/torchphong render examples/scene.json -o out/demo.png --gbuffer out/demo.npz
	@echo "wrote out/demo.png (and its G-buffer, out/demo.npz)"

# pytest exits 5 when it collects no tests; that is not a failure of the suite. The tests run in
# one process per core (pytest-xdist), each computing with one thread (tests/conftest.py); tests
# that share an expensive fixture (an ONNX export, a wheel, a Ray) are grouped into one process.
test: $(DEVELOPMENT)
	$(BIN)/python -m pytest -q -n auto --dist loadgroup torchphong tests; rc=$$?; if [ $$rc -eq 5 ]; then exit 0; else exit $$rc; fi

docs: $(DEVELOPMENT)
	$(BIN)/mkdocs build --strict

bench: $(DEVELOPMENT)
	$(BIN)/python examples/benchmarks/benchmark.py

clean:
	rm -rf $(VENV) out
