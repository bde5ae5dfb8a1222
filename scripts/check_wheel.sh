#!/usr/bin/env bash
# Build the release wheel and prove it is one stable-ABI (abi3) wheel that installs and runs.
#
#   scripts/check_wheel.sh                 # test with python3
#   PYTHONS="python3.9 python3.13" scripts/check_wheel.sh
#
# For each interpreter: a fresh venv (no system packages), `pip install` of the wheel
# (its runtime dependencies come from the package index), then `shrs demo` in a temporary
# folder, whose outputs are checked. Exits non-zero on the first failure.
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHONS=${PYTHONS:-python3}
WORK=$(mktemp -d)
trap 'rm -rf "$WORK"' EXIT

python3 -m maturin build --release --quiet --out "$WORK/dist"
shopt -s nullglob
wheels=("$WORK"/dist/shrs-*.whl)
if [ "${#wheels[@]}" -ne 1 ]; then
    echo "check_wheel: expected one wheel, got ${#wheels[@]}: ${wheels[*]:-none}" >&2
    exit 1
fi
wheel=${wheels[0]}
case "$(basename "$wheel")" in
    *-cp39-abi3-*) ;;
    *) echo "check_wheel: $(basename "$wheel") is not a cp39-abi3 wheel" >&2; exit 1 ;;
esac
python3 - "$wheel" <<'PY'
import sys, zipfile
names = set(zipfile.ZipFile(sys.argv[1]).namelist())
missing = [n for n in ("shrs/__init__.py", "shrs/_core.pyi", "shrs/py.typed", "shrs/batch.py") if n not in names]
if missing or not any(n.startswith("shrs/_core") and n.endswith(".so") or n.endswith(".pyd") for n in names):
    sys.exit(f"check_wheel: the wheel lacks {missing or 'the compiled extension'}")
PY
echo "check_wheel: built $(basename "$wheel")"

for python in $PYTHONS; do
    venv="$WORK/venv-$(basename "$python")"
    "$python" -m venv "$venv"
    "$venv/bin/python" -m pip install --quiet --disable-pip-version-check "$wheel"
    mkdir -p "$WORK/smoke-$(basename "$python")"
    (
        cd "$WORK/smoke-$(basename "$python")"
        "$venv/bin/shrs" demo out > demo.log
        "$venv/bin/python" - <<'PY'
import json, pathlib, sys
import shrs
report = json.loads(pathlib.Path("out/report.json").read_text())
assert report["inpainted_watertight"], report
assert report["msd"] < 0.05, report
for path in report["outputs"].values():
    assert pathlib.Path(path).stat().st_size > 0, path
fit = shrs.SHFit.load("out/demo_fit.npz")
assert fit.lmax == report["lmax"]
print(f"check_wheel: shrs {shrs.__version__} on Python {sys.version.split()[0]}: demo ok (msd {report['msd']:.3g})")
PY
    )
done
