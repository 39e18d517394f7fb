# Segmentation regression check for a repository of G-buffer captures, on GitLab CI.
# Copy to .gitlab-ci.yml (or include it). It scores captures/ with rules/scene.toml, fails
# the pipeline when a gate fails, and shows each gate as a test in the merge request.
# Refresh the baseline by running the evaluate command locally and committing baseline.json.
gbuf-regression:
  image: python:3.11-slim
  variables:
    CAPTURES: captures
    PROFILE: unreal-gbuffer
    RULES: rules/scene.toml
    NUMBA_CACHE_DIR: "$CI_PROJECT_DIR/.cache/numba"
    PIP_CACHE_DIR: "$CI_PROJECT_DIR/.cache/pip"
  cache:
    key: gbuf
    paths:
      - .cache/
  script:
    - pip install gbuftools
    # `|| status=$?` keeps going after a failed gate, so compare runs and both reports are kept.
    - status=0
    - >
      gbuf evaluate "$CAPTURES" --profile "$PROFILE" --rules "$RULES"
      --output candidate.json --html report.html
      --fail-under mean_iou=0.80 --fail-under class:foliage.iou=0.90
      --junit evaluate.xml || status=$?
    - >
      gbuf compare baseline.json candidate.json
      --max-drop mean_iou=0.01 --max-drop class:foliage.iou=0.02
      --junit compare.xml || status=$?
    - exit $status
  artifacts:
    when: always
    paths:
      - candidate.json
      - report.html
    reports:
      junit:
        - evaluate.xml
        - compare.xml
