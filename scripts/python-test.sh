#!/usr/bin/env bash
# The Gymnasium binding (python/softq-gym): builds its wheel with maturin, installs it in a
# fresh virtual environment with Gymnasium and NumPy from PyPI, and runs its tests — from a
# folder outside the repository, on the installed wheel alone — against the Rust `evaluate`
# stage's quick expert trace; then the same from the sdist, compiled by pip in a second fresh
# environment. Usage: scripts/python-test.sh path/to/softq
# Prints why and passes when this machine cannot (no softq binary at the path given, no python3
# with venv, no access to PyPI),
# fails instead under SOFTQ_STRICT=1; once the packages are installed, any failure fails.
set -euo pipefail
cd "$(dirname "$0")/.."
softq="${1:?usage: scripts/python-test.sh path/to/softq}"
work="$(mktemp -d /tmp/softq-python.XXXXXX)"
trap 'rm -rf "$work"' EXIT
# SOFTQ_STRICT=1 (set by .ci/run): a skip is a failure, so CI cannot pass without the check.
skip() {
  if [ "${SOFTQ_STRICT:-0}" = 1 ]; then echo "python binding: FAILED (strict mode, would skip): $*"; exit 1; fi
  echo "python binding: skipped: $*"; exit 0
}
[ -x "$softq" ] || skip "no softq binary at $softq"
command -v python3 >/dev/null || skip "no python3"
python3 -m venv "$work/venv" >/dev/null 2>&1 || skip "python3 cannot make a virtual environment"
py="$work/venv/bin/python"
"$py" -m pip install --quiet --disable-pip-version-check "maturin>=1.5,<2" "gymnasium>=1.1" "numpy>=1.24" \
    || skip "cannot install maturin, gymnasium and numpy from PyPI"
echo "python binding: building the wheel"
(cd python/softq-gym && "$work/venv/bin/maturin" build --release --locked --interpreter "$py" -o "$work/wheels")
"$py" -m pip install --quiet --disable-pip-version-check --no-deps "$work"/wheels/softq_gym-*.whl
# The Rust side of the bit-for-bit test: the quick expert walk's trace.
"$softq" --results "$work/results" --figures "$work/figures" run experiments/expert_walk.toml --profile quick >/dev/null
trace="$(grep -l 'controller = "expert_trot"' "$work"/results/cache/evaluate/*/manifest.toml \
    | xargs grep -L 'servo_travel' | head -n 1 | xargs dirname)/trace.csv"
# A quick DNN surrogate and the collection it was fitted on, for SoftQSurrogate.
"$softq" --results "$work/results" --figures "$work/figures" run experiments/surrogate_horizon.toml --profile quick >/dev/null
fit="$(grep -l 'kind = "dnn"' "$work"/results/cache/fit/*/manifest.toml | head -n 1 | xargs dirname)"
data="$work/results/cache/collect/$(sed -n 's/^from = "\([0-9a-f]*\)"/\1/p' "$fit/manifest.toml" | head -n 1)"
# A quick trained agent, for the check of examples/load_agent.py's tensor names (no torch).
"$softq" --results "$work/results" --figures "$work/figures" run experiments/sac_point_mass.toml --profile quick >/dev/null
agent="$(ls -d "$work"/results/cache/train/*/ | head -n 1)"
# The tests and the example they read, copied out: they run where no checkout is, with the
# robot packaged in the wheel (SOFTQ_REPO_ROBOT only to compare the two).
mkdir -p "$work/outside/examples"
cp python/softq-gym/tests/*.py "$work/outside/"
cp python/softq-gym/examples/*.py "$work/outside/examples/"
repo="$PWD"
(cd "$work/outside" && env -u SOFTQ_ROBOT SOFTQ_REPO_ROBOT="$repo/robots/softq.toml" \
    SOFTQ_EXPERT_TRACE="$trace" SOFTQ_FIT="$fit" SOFTQ_FIT_DATA="$data" SOFTQ_AGENT="$agent" \
    SOFTQ_EXAMPLES="$work/outside/examples" "$py" -m unittest discover -s . -v)
# The sdist: built here, installed (compiled from source by pip) into a second fresh virtual
# environment, and the same tests run on it from the folder outside the repository.
echo "python binding: building and installing the sdist"
(cd python/softq-gym && "$work/venv/bin/maturin" sdist -o "$work/sdist")
python3 -m venv "$work/sdvenv"
sdpy="$work/sdvenv/bin/python"
"$sdpy" -m pip install --quiet --disable-pip-version-check "$work"/sdist/softq_gym-*.tar.gz
(cd "$work/outside" && env -u SOFTQ_ROBOT SOFTQ_REPO_ROBOT="$repo/robots/softq.toml" \
    SOFTQ_EXPERT_TRACE="$trace" SOFTQ_FIT="$fit" SOFTQ_FIT_DATA="$data" SOFTQ_AGENT="$agent" \
    SOFTQ_EXAMPLES="$work/outside/examples" "$sdpy" -m unittest discover -s . -v)
