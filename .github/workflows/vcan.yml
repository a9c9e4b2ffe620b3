name: tests (with vcan when the runner allows)

on:
  push:
  pull_request:

jobs:
  test:
    runs-on: ubuntu-latest
    timeout-minutes: 20
    steps:
      - uses: actions/checkout@v4
      - uses: actions/setup-python@v5
        with:
          python-version: "3.11"
      - name: Bring up vcan0 and vcan1 (best effort)
        run: |
          sudo tools/setup_vcan.sh vcan0
          sudo tools/setup_vcan.sh vcan1
          # where both came up, a socketcan test that would skip fails instead
          if ip link show vcan0 && ip link show vcan1; then
            echo "AOPI_REQUIRE_VCAN=1" >> "$GITHUB_ENV"
          fi
      - name: Lint (import-linter contracts, ruff, mypy)
        run: make lint PYTHON=python
      - name: Test suite
        env:
          CI: "1"
        run: make test PYTHON=python
      - name: Determinism (the same digests under other CPUs' kernels)
        run: make test-determinism PYTHON=python
      - name: SocketCAN tests (skip with a reason when vcan0/vcan1 are absent)
        env:
          CI: "1"
        run: .venv/bin/python -m pytest -m socketcan -rs -v
