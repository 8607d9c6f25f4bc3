# The README's test command, headless, on a fresh Ubuntu runner: `make test` installs
# .venv (SUMO from its PyPI wheels, no SUMO_HOME), Chromium and Xvfb, then runs ruff, the
# documentation site built strictly and every test with the real SUMO.
name: test
on:
  push:
  pull_request:
jobs:
  test:
    runs-on: ubuntu-latest
    timeout-minutes: 40
    steps:
      - uses: actions/checkout@v4
      - uses: actions/setup-python@v5
        with:
          python-version: "3.11"
      - name: make test
        run: make test PYTHON=python3
