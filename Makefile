# kembla: set-up, main job and tests (README.md). Everything installs into .venv.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: setup demo test test-fast bench clean

$(BIN)/kembla: pyproject.toml
	@# libLLVM >= 16 for Mitsuba's fast llvm_ad_* variants (best effort: needs apt and root)
	-@if command -v apt-get >/dev/null 2>&1 && [ "$$(id -u)" = 0 ] && ! ls /usr/lib/*/libLLVM-19* >/dev/null 2>&1; then \
		(apt-get update -qq && apt-get install -y -qq libllvm19) >/dev/null 2>&1 || echo "note: could not install libllvm19; rendering will fall back to scalar variants"; fi
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[test]'
	@touch $@

setup: $(BIN)/kembla

demo: setup
	$(BIN)/kembla demo --out out/demo

test: setup
	$(BIN)/python -m pytest

# the core mathematics only, under a minute: the edit-test loop
test-fast: setup
	$(BIN)/python -m pytest -m "not slow"

bench: setup
	$(BIN)/python bench/bench_adjust.py
	$(BIN)/python bench/bench_render.py

clean:
	rm -rf $(VENV) out .pytest_cache
