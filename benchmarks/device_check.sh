#!/usr/bin/env bash
# The GPU check, prepared to fit a short lease of a GPU machine (one command, ~8 minutes):
# the engine's tests on the GPU backend, then the study scene's throughput at 1x, 10x and 100x
# its particle count, each row with its kernel breakdown and its error against the f64 run.
#
#   bash benchmarks/device_check.sh            # ARCH=cuda; results into $OUT (default /tmp/gpu)
#   ARCH=vulkan STEPS=500 bash benchmarks/device_check.sh
#
# On a machine without taichi, put the wheels in .whl/ first (taichi and its dill; the cp312
# taichi wheel is ~56 MB), e.g. `python3 -m pip download --no-deps --only-binary=:all:
# --python-version 3.12 --platform manylinux_2_27_x86_64 -d .whl taichi==1.7.4 dill`; they are
# installed into /tmp/site. Without netCDF4 a test that writes a Dataset fails with its import
# error in pytest.log (the engine's GPU paths do not depend on it). TESTS and TILES choose
# the test files and the tilings ("" skips a part).
# The flowing state the throughput rows start from is made once (minutes on a CPU, less on a
# GPU) unless benchmarks/results/.cache/ already holds it.
set -uo pipefail
cd "$(dirname "$0")/.."
ARCH=${ARCH:-cuda}
OUT=${OUT:-/tmp/gpu}
STEPS=${STEPS:-2000}
mkdir -p "$OUT"
export PYTHONUNBUFFERED=1
PY=${PYTHON:-python3}
if compgen -G ".whl/*.whl" > /dev/null; then
  $PY -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade \
      --target /tmp/site .whl/*.whl || exit 1
  export PYTHONPATH=/tmp/site
fi
export PYTHONPATH=${PYTHONPATH:+$PYTHONPATH:}$PWD
(command -v nvidia-smi > /dev/null && nvidia-smi --query-gpu=name,memory.total,driver_version \
   --format=csv) > "$OUT/device.txt" 2>&1
$PY -c "import taichi as ti; ti.init(arch=getattr(ti, '$ARCH')); \
print('taichi', ti.__version__, 'arch', ti.lang.impl.current_cfg().arch)" 2> "$OUT/init.log" \
  | tee -a "$OUT/device.txt" || { echo "taichi init on $ARCH failed: $OUT/init.log"; exit 1; }
TESTS=${TESTS-tests/test_engine_contact.py tests/test_engine_neighbors.py tests/test_engine_steploop.py tests/test_engine_conservation.py}
TILES=${TILES-1x1 2x5 10x10}
# 1. the engine's tests on this backend (correctness before speed)
if [ -n "$TESTS" ]; then
  timeout 300 $PY -m pytest -p no:cacheprovider -n 0 -q --arch "$ARCH" -m "not slow" $TESTS \
    2>&1 | tee "$OUT/pytest.log" | tail -5
fi
# 2. throughput and error, the study scene at 1x, 10x and 100x (no LAMMPS there)
for t in $TILES; do
  tile="${t/x/ }"
  name="throughput_${ARCH}_tile$t.json"
  timeout 150 $PY benchmarks/throughput.py --arch "$ARCH" --tile $tile --skip-lammps --no-fast \
    --steps "$STEPS" --repeats 3 --out "$OUT/$name" 2>&1 | tee -a "$OUT/throughput.log" | tail -8
done
ls -la "$OUT"
