#!/usr/bin/env bash
# Packaging check (not part of the test run): build the bundle, then start it under a virtual
# X display with `gui --smoke` (opens the demo, draws one stroke, exits 0) from a read-only
# copy of nothing but the bundle, with an empty HOME, so it cannot lean on the source tree or
# on a warm Numba cache. Prints the bundle size and the start-up times (cold and warm cache).
set -euo pipefail
cd "$(dirname "$0")/.."

[ "${SKIP_BUILD:-0}" = 1 ] || bash packaging/build.sh
BUNDLE=dist/wrinkle-studio
[ -x "$BUNDLE/wrinkle-studio" ] || { echo "check: $BUNDLE/wrinkle-studio is missing" >&2; exit 1; }

home=$(mktemp -d)
trap 'chmod -R u+w "$home"; rm -rf "$home"' EXIT
cp -a "$BUNDLE" "$home/bundle"
chmod -R a-w "$home/bundle"
run_smoke() {
  env -i PATH=/usr/bin:/bin HOME="$home" LANG=C.UTF-8 \
    xvfb-run -a -s "-screen 0 1280x800x24" "$home/bundle/wrinkle-studio" gui --smoke
}
"$home/bundle/wrinkle-studio" --version
for run in cold warm; do
  start=$EPOCHREALTIME
  run_smoke
  end=$EPOCHREALTIME
  printf 'check: %s start (Numba cache %s): %.1f s to smoke-test exit\n' "$run" "$run" "$(awk "BEGIN{print $end - $start}")"
done
[ -n "$(ls -A "$home/.cache/wrinkle-studio/numba" 2>/dev/null)" ] || {
  echo "check: the bundle wrote no Numba cache under \$HOME/.cache/wrinkle-studio/numba" >&2; exit 1; }
echo "check: bundle size $(du -sh "$BUNDLE" | cut -f1) ($(find "$BUNDLE" -type f | wc -l) files)"
echo "check: ok"
