# Segmentation regression check for a repository of G-buffer captures, on GitHub Actions.
# Copy to .github/workflows/gbuf.yml. It scores the captures in captures/ with the rules in
# rules/scene.toml, fails the job when a score drops below its floor or more than the allowed
# drop below the committed baseline, and shows each gate as a test in the job summary.
# Refresh the baseline by running the evaluate step locally and committing baseline.json.
name: segmentation regression

on:
  push:
  pull_request:

jobs:
  gbuf:
    runs-on: ubuntu-latest
    env:
      CAPTURES: captures
      PROFILE: unreal-gbuffer
      RULES: rules/scene.toml
    steps:
      - uses: actions/checkout@v4
        with:
          lfs: true  # EXR captures usually live in Git LFS
      - uses: actions/setup-python@v5
        with:
          python-version: "3.11"
          cache: pip
      - name: Install gbuftools
        run: pip install gbuftools
      - name: Keep compiled kernels between runs
        run: echo "NUMBA_CACHE_DIR=$HOME/.cache/gbuf-numba" >> "$GITHUB_ENV"
      - uses: actions/cache@v4
        with:
          path: ~/.cache/gbuf-numba
          key: numba-${{ runner.os }}-py3.11
      - name: Evaluate the captures
        run: >
          gbuf evaluate "$CAPTURES" --profile "$PROFILE" --rules "$RULES"
          --output candidate.json --html report.html
          --fail-under mean_iou=0.80 --fail-under class:foliage.iou=0.90
          --junit evaluate.xml
      - name: Compare with the baseline
        if: always() && hashFiles('candidate.json') != ''
        run: >
          gbuf compare baseline.json candidate.json
          --max-drop mean_iou=0.01 --max-drop class:foliage.iou=0.02
          --junit compare.xml
      - name: Publish the gates as test results
        if: always()
        uses: mikepenz/action-junit-report@v4
        with:
          report_paths: "*.xml"
      - name: Keep the reports
        if: always()
        uses: actions/upload-artifact@v4
        with:
          name: gbuf-reports
          path: |
            candidate.json
            report.html
            *.xml
