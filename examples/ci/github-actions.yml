# Gate a mission team's pipeline on lifedet: solve, verify, publish the validation report.
# Exit codes of `lifedet verify` / `lifedet report`: 0 nothing critical or major violated,
# 1 a blocking violation (or INCONCLUSIVE with --strict), 2 unusable input, 3 internal error
# or a failed tool self-check. The job fails on anything but 0 — after the artefacts upload.
name: policy-verification

on:
  push:
  pull_request:

jobs:
  verify:
    runs-on: ubuntu-latest
    steps:
      - uses: actions/checkout@v4
      - uses: actions/setup-python@v5
        with:
          python-version: "3.11"
      - name: Install lifedet
        run: pip install "lifedet @ git+https://github.com/YOUR-ORG/lifedet.git"   # or: pip install -e .
      - name: Solve the mission's policy
        run: lifedet solve --mission missions/our-mission.toml -o policy.npz --quiet
      - name: Verify (JUnit + HTML report)
        id: verify
        continue-on-error: true
        run: lifedet verify policy.npz specs/ --strict --junit junit.xml --json-out verdicts.json --html report.html
      - name: Upload the report and the verdicts
        if: always()
        uses: actions/upload-artifact@v4
        with:
          name: policy-verification
          path: |
            report.html
            junit.xml
            verdicts.json
            policy.npz
      - name: Fail the job on a blocking verdict
        if: steps.verify.outcome != 'success'
        run: |
          echo "lifedet verify failed: see report.html in the artefacts (exit 1 = a critical or major property is violated)"
          exit 1
