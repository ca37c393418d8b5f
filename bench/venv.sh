# Sourced by the bench scripts: the Python references live in bench-venv/ (ignored by git),
# shared by every script. Each script asks for what it imports, pinned to the versions the
# tables in docs/benchmarks.md were measured with, so one script's install never leaves
# another's import missing; the versions measured against are printed.
#
#   bench_need MODULE PIP_SPEC [PIP_SPEC ...]
bench_venv_python=bench-venv/bin/python
if [ ! -x "$bench_venv_python" ]; then python3 -m venv bench-venv; fi
bench_need() {
  local module="$1"
  shift
  local want
  want=$(printf '%s\n' "$@" | sed -n 's/^[^=]*==//p' | head -1)
  local have
  have=$("$bench_venv_python" -c "import $module; print($module.__version__)" 2>/dev/null || true)
  if [ -z "$have" ] || { [ -n "$want" ] && [ "$have" != "$want" ]; }; then
    echo "bench-venv: installing $* (found ${have:-none})" >&2
    bench-venv/bin/pip install --quiet "$@"
    have=$("$bench_venv_python" -c "import $module; print($module.__version__)")
  fi
  echo "reference: $module $have" >&2
}
