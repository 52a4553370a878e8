# Nightly regression: the whole suite (regression/nightly.toml) against the committed baseline.
# The report (summary.md, junit.xml, PNGs, results.json, history) is kept as an artifact; the
# history file is carried from night to night in the cache so that `fleetsafe regress history`
# can plot trends. Exit code 1 (something regressed) fails the job; 2 means it could not run.
name: nightly-regression

on:
  schedule:
    - cron: "17 2 * * *"      # every night at 02:17 UTC
  workflow_dispatch: {}

jobs:
  regress:
    runs-on: ubuntu-latest
    timeout-minutes: 90
    steps:
      - uses: actions/checkout@v4
      - uses: actions/setup-python@v5
        with:
          python-version: "3.11"
      - name: Restore the regression history
        uses: actions/cache/restore@v4
        with:
          path: out/nightly/history.jsonl
          key: regression-history-${{ github.run_id }}
          restore-keys: regression-history-
      - name: Run the suite
        run: make nightly
      - name: Trend plots
        if: always()
        run: |
          if [ -f out/nightly/history.jsonl ]; then
            .venv/bin/fleetsafe regress history out/nightly/history.jsonl --out out/nightly/trend
          fi
      - name: Keep the history
        if: always()
        uses: actions/cache/save@v4
        with:
          path: out/nightly/history.jsonl
          key: regression-history-${{ github.run_id }}
      - name: Summary
        if: always()
        run: |
          if [ -f out/nightly/summary.md ]; then cat out/nightly/summary.md >> "$GITHUB_STEP_SUMMARY"; fi
      - name: Keep the report
        if: always()
        uses: actions/upload-artifact@v4
        with:
          name: nightly-regression-report
          path: out/nightly/
      - name: Publish the JUnit results
        if: always()
        uses: mikepenz/action-junit-report@v4
        with:
          report_paths: out/nightly/junit.xml
