# A CI gate for your own repository: copy this file to .github/workflows/ and
# scenario.yaml and requirements.txt beside it to your repository's top (edit them).
# It installs hsc-cosim and your package from PyPI-style requirements (SUMO comes as
# its PyPI wheels: no apt packages, no browser), runs a short study of your scenario
# whose --expect lines say what must hold, and publishes the JUnit report and the
# study's report. A failed expectation or session fails the job (exit status 1).
name: hsc-cosim gate
on:
  push:
  pull_request:
jobs:
  gate:
    runs-on: ubuntu-latest
    timeout-minutes: 30
    steps:
      - uses: actions/checkout@v4
      - uses: actions/setup-python@v5
        with:
          python-version: "3.11"
      - name: install
        run: python -m pip install -r requirements.txt
      - name: study
        # Each --expect: a bound on a group's mean (0.2:collisions<=0), or a bound on
        # the change against a baseline of the study, paired by traffic seed, whose
        # whole 95 % interval must pass (at most 50 % more speed spread than 0 %).
        run: |
          mkdir -p results
          hsc-cosim study scenario.yaml --out results/gate --workers 2 \
            --conditions automated --penetrations 0,0.2 --traffic-seeds 1-3 \
            --expect '0.2:collisions<=0' \
            --expect '0.2:speed_std_mps<=share=0:+50%' \
            --expect '0.2:mean_speed_mps>=share=0:-25%' \
            --junit results/junit.xml
      - name: publish
        if: always()
        uses: actions/upload-artifact@v4
        with:
          name: hsc-cosim-gate
          path: |
            results/junit.xml
            results/gate/report.md
            results/gate/metrics.csv
          if-no-files-found: warn
