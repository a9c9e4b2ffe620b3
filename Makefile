# Every target bootstraps .venv on a fresh machine (python3 -m venv + pinned install).
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp
# what make installs: the robot stack plus every extra the demo, the tests and lint use
EXTRAS := advise,experiment,export,test,lint

.PHONY: demo test test-vcan test-determinism lint bench fuzz clean venv

venv: $(STAMP)

$(STAMP): pyproject.toml constraints.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -c constraints.txt -e ".[$(EXTRAS)]"
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/aopi demo
	@echo
	@echo "== the paper's comparison, reduced (aopi experiment --quick; the full run is in docs/experiment/) =="
	rm -rf out/experiment-quick   # the outputs of an earlier make demo: a rerun replaces them
	$(VENV)/bin/aopi experiment --quick --out out/experiment-quick

# the whole suite once, on both cores (pytest-xdist)
test: $(STAMP)
	$(PY) -m pytest -q -n 2 --dist loadgroup

# the determinism tests (tests/determinism) under several OpenBLAS kernels, numpy's SIMD
# levels off and glibc's libm without FMA: every configuration must give the same digests
test-determinism: $(STAMP)
	mkdir -p out
	$(PY) -m tools.check_determinism --out out/determinism.json

# The socketcan-marked tests for real, in a QEMU guest with vcan0/vcan1 (no AF_CAN here);
# the kernel, busybox and initramfs are cached in build/vcan-guest/. VCAN_ARGS: e.g. -- -x
test-vcan: $(STAMP)
	$(PY) -m tools.vcan_guest $(VCAN_ARGS)

# layering contracts (import-linter), style (ruff) and types (mypy: strict for rmp_can)
lint: $(STAMP)
	$(VENV)/bin/lint-imports
	$(VENV)/bin/ruff check rmp_can virtual_rmp aopi_hw tools tests
	$(VENV)/bin/mypy

# BENCH_LOOP_S: real-time loop run length (the figures in the README are from 600 s)
BENCH_LOOP_S ?= 60

bench: $(STAMP)
	mkdir -p out
	$(PY) -m tools.bench_codec --out out/bench_codec.json
	$(PY) -m tools.bench_policy --out out/bench_policy.json
	$(PY) -m tools.bench_emulator --out out/bench_emulator.json
	if command -v valgrind >/dev/null; then $(PY) -m tools.bench_instructions --out out/bench_instructions.json; \
	else echo "valgrind not installed: tools/bench_instructions.py skipped"; fi
	$(PY) -m tools.bench_loop --duration $(BENCH_LOOP_S) --out out/bench_loop.json

# FUZZ_N: inputs for the long fuzz (the suite runs a short hypothesis version of it)
FUZZ_N ?= 1000000

fuzz: $(STAMP)
	$(PY) -m pip install --quiet --disable-pip-version-check -c constraints.txt -e ".[fuzz]" \
	  || echo "atheris did not install: fuzzing with the random/mutation engine"
	$(PY) -m tools.fuzz --iterations $(FUZZ_N)

# (the *.so/*.c/*.sha256 beside the sources: leftovers of the compiled build that issue 26
# removed; Python would import such a .so ahead of its .py)
clean:
	rm -rf $(VENV) out .pytest_cache .hypothesis build/lib build/bdist.*
	rm -f rmp_can/*.so virtual_rmp/*.so aopi_hw/*.so rmp_can/*.c virtual_rmp/*.c aopi_hw/*.c \
	  rmp_can/*.sha256 virtual_rmp/*.sha256 aopi_hw/*.sha256
