#!/usr/bin/env bash
# Runs the test suite; exits non-zero when tests fail AND when pytest collects no test (exit 5).
set -u
PYTHON=${1:-.venv/bin/python}
"$PYTHON" -m pytest -q "${@:2}"
rc=$?
if [ "$rc" -eq 5 ]; then
  echo "run_tests: pytest collected no tests: failing on purpose" >&2
  exit 1
fi
exit "$rc"
