# Every target bootstraps .venv on a fresh machine (python3 -m venv + pinned install).
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp
# what make installs: the robot stack plus every extra the demo, the tests and lint use
EXTRAS := advise,experiment,export,test,lint,build

.PHONY: demo test test-vcan lint bench fuzz clean venv

venv: $(STAMP)

$(STAMP): pyproject.toml constraints.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	# AOPI_HW_PURE=1: pip's build compiles nothing; the rule below compiles in place, once
	AOPI_HW_PURE=1 $(PY) -m pip install --quiet --disable-pip-version-check -c constraints.txt -e ".[$(EXTRAS)]"
	touch $(STAMP)

# The compiled hot path (setup.py, rmp_can/_accel.py), rebuilt incrementally after an edit;
# a stale extension is never imported anyway (its .py is), only slower. No C compiler: the
# build warns and the pure-Python modules run (the same results).
ACCEL     := $(VENV)/.accel-stamp
ACCEL_SRC := setup.py $(wildcard rmp_can/*.py virtual_rmp/*.py aopi_hw/*.py */*.pxd)

$(ACCEL): $(STAMP) $(ACCEL_SRC)
	$(PY) -W ignore setup.py -q build_ext --inplace
	touch $(ACCEL)

demo: $(ACCEL)
	$(VENV)/bin/aopi demo
	@echo
	@echo "== the paper's comparison, reduced (aopi experiment --quick; the full run is in docs/experiment/) =="
	rm -rf out/experiment-quick   # the outputs of an earlier make demo: a rerun replaces them
	$(VENV)/bin/aopi experiment --quick --out out/experiment-quick

# the whole suite on the build make compiled, then the wire, emulator and loop tests again on
# the pure-Python modules (a robot's laptop with no C compiler; ~15 s)
test: $(ACCEL)
	$(PY) -m pytest -q
	AOPI_HW_PURE=1 $(PY) -m pytest -q tests/rmp_can tests/virtual_rmp tests/loop

# The socketcan-marked tests for real, in a QEMU guest with vcan0/vcan1 (no AF_CAN here);
# the kernel, busybox and initramfs are cached in build/vcan-guest/. VCAN_ARGS: e.g. -- -x
test-vcan: $(ACCEL)
	$(PY) tools/vcan_guest.py $(VCAN_ARGS)

# layering contracts (import-linter), style (ruff) and types (mypy: strict for rmp_can)
lint: $(STAMP)
	$(VENV)/bin/lint-imports
	$(VENV)/bin/ruff check rmp_can virtual_rmp aopi_hw faultlab tools tests
	$(VENV)/bin/mypy

# BENCH_LOOP_S: real-time loop run length (the figures in the README are from 600 s)
BENCH_LOOP_S ?= 60

bench: $(ACCEL)
	mkdir -p out
	$(PY) tools/bench_codec.py --out out/bench_codec.json
	$(PY) tools/bench_policy.py --out out/bench_policy.json
	$(PY) tools/bench_emulator.py --out out/bench_emulator.json
	if command -v valgrind >/dev/null; then $(PY) tools/bench_instructions.py --out out/bench_instructions.json; \
	else echo "valgrind not installed: tools/bench_instructions.py skipped"; fi
	$(PY) tools/bench_loop.py --duration $(BENCH_LOOP_S) --out out/bench_loop.json

# FUZZ_N: inputs for the long fuzz (the suite runs a short hypothesis version of it)
FUZZ_N ?= 1000000

fuzz: $(STAMP)
	$(PY) -m pip install --quiet --disable-pip-version-check -c constraints.txt -e ".[fuzz]" \
	  || echo "atheris did not install: fuzzing with the random/mutation engine"
	$(PY) tools/fuzz.py --iterations $(FUZZ_N)

clean:
	rm -rf $(VENV) out .pytest_cache .hypothesis build/temp.* build/lib.*
	rm -f rmp_can/*.c virtual_rmp/*.c aopi_hw/*.c rmp_can/*.sha256 virtual_rmp/*.sha256 \
	  aopi_hw/*.sha256 rmp_can/*.so virtual_rmp/*.so aopi_hw/*.so
