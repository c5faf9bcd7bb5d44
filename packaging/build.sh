#!/usr/bin/env bash
# Build the Wrinkle Studio bundle into dist/wrinkle-studio/ with PyInstaller (installed into the
# virtual environment first when missing). PYTHON picks the environment's interpreter
# (default: .venv/bin/python, else /work/venv/bin/python, else python3).
set -euo pipefail
cd "$(dirname "$0")/.."

if [ -z "${PYTHON:-}" ]; then
  for candidate in .venv/bin/python /work/venv/bin/python; do
    if [ -x "$candidate" ]; then PYTHON=$candidate; break; fi
  done
  PYTHON=${PYTHON:-python3}
fi
if ! "$PYTHON" -c "import PyInstaller" 2>/dev/null; then
  echo "build: installing PyInstaller into $("$PYTHON" -c 'import sys; print(sys.prefix)')"
  "$PYTHON" -m pip install -q --disable-pip-version-check "pyinstaller>=6.5"
fi
"$PYTHON" -m PyInstaller --noconfirm --clean --log-level WARN \
  --distpath dist --workpath build/pyinstaller packaging/wrinkle-studio.spec
echo "build: dist/wrinkle-studio/wrinkle-studio ($(du -sh dist/wrinkle-studio | cut -f1))"
