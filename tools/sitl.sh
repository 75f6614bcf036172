#!/usr/bin/env bash
# `make sitl`: build PX4 v1.16 SITL (SIH quadrotor, px4_sitl_nofft) and ArduCopter SITL from fetched
# sources with the recipe ../shared/sitl/build_sitl.sh, into a cache outside the checkout.
#
#   TUNNELNAV_SITL_DIR     the cache (default ${XDG_CACHE_HOME:-~/.cache}/tunnelnav/sitl); test/sitl flies
#                          the simulators found there
#   TUNNELNAV_SITL_MIRROR  the folder of fetched snapshots <owner>+<name>/repo (default: .mirror beside the
#                          shared folder, where the `fetch` tool puts them)
#   TUNNELNAV_SITL_RECIPE  the recipe (default ../shared/sitl/build_sitl.sh beside the checkout)
#   TUNNELNAV_SITL_REBUILD=1  rebuild even when nothing changed
#   arguments: which autopilots (px4 ardupilot; default both)
#
# Idempotent: an autopilot is rebuilt only when its binary is missing or its stamp (the recipe's sha256 and the
# source commit) differs. A build without a stamp (made by running the recipe by hand) at the wanted commit is
# adopted. Never part of `make test`.
set -euo pipefail
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
RECIPE="${TUNNELNAV_SITL_RECIPE:-$REPO/../shared/sitl/build_sitl.sh}"
[ -f "$RECIPE" ] || { echo "make sitl: no build recipe at $RECIPE (set TUNNELNAV_SITL_RECIPE)" >&2; exit 2; }
RECIPE="$(cd -P "$(dirname "$RECIPE")" && pwd -P)/$(basename "$RECIPE")"
SHARED_ROOT="$(cd -P "$(dirname "$RECIPE")/../.." && pwd -P)"   # the folder holding shared/ (symlinks resolved) and .mirror/
MIRROR="${TUNNELNAV_SITL_MIRROR:-$SHARED_ROOT/.mirror}"
SITL="${TUNNELNAV_SITL_DIR:-${XDG_CACHE_HOME:-$HOME/.cache}/tunnelnav/sitl}"
WANT="${*:-px4 ardupilot}"
say() { printf 'make sitl: %s\n' "$*"; }
git_() { git -c safe.directory='*' "$@"; }

# --- the sources: every snapshot the recipe's header lists ------------------------------------------------
mapfile -t REPOS < <(sed -n 's/^#[[:space:]]*[0-9]\+\.[[:space:]]*github:\([^[:space:]]*\).*/\1/p' "$RECIPE")
[ ${#REPOS[@]} -gt 0 ] || { echo "make sitl: $RECIPE lists no github: snapshots" >&2; exit 2; }
missing=()
for r in "${REPOS[@]}"; do [ -d "$MIRROR/${r/\//+}/repo" ] || missing+=("$r"); done
if [ ${#missing[@]} -gt 0 ]; then
  {
    echo "make sitl: ${#missing[@]} of ${#REPOS[@]} source snapshots are missing from $MIRROR"
    echo "  fetch them (the fetch tool), then run make sitl again (or set TUNNELNAV_SITL_MIRROR):"
    for r in "${missing[@]}"; do echo "    fetch github:$r"; done
  } >&2
  exit 3
fi

# --- what each autopilot's build is made of --------------------------------------------------------------
recipe_value() { sed -n "s/^$1=\([0-9a-zA-Z.]*\).*/\1/p" "$RECIPE" | head -1; }
PX4_SNAP="$MIRROR/bhanuprakashjh+PX4-Autopilot-Private/repo"
AP_SNAP="$MIRROR/blitzy-public-samples+ardupilot-blitzy/repo"
px4_commit() {
  git_ -C "$PX4_SNAP" rev-parse -q --verify "refs/tags/$(recipe_value PX4_TAG)^{commit}" 2>/dev/null ||
    recipe_value PX4_COMMIT
}
ap_commit() {
  local c; c="$(recipe_value AP_COMMIT)"
  git_ -C "$AP_SNAP" cat-file -e "$c^{commit}" 2>/dev/null && echo "$c" || git_ -C "$AP_SNAP" rev-parse HEAD
}
RECIPE_SHA="$(sha256sum "$RECIPE" | cut -d' ' -f1)"
declare -A BIN=([px4]="$SITL/PX4-Autopilot/build/px4_sitl_nofft/bin/px4"
                [ardupilot]="$SITL/ardupilot/build/sitl/bin/arducopter")
declare -A SRC=([px4]="$SITL/PX4-Autopilot" [ardupilot]="$SITL/ardupilot")

mkdir -p "$SITL"
SITL="$(cd -P "$SITL" && pwd -P)"
case "$SITL/" in "$(cd -P "$REPO" && pwd -P)"/*) echo "make sitl: TUNNELNAV_SITL_DIR=$SITL is inside the checkout" >&2; exit 2 ;; esac
exec 9>"$SITL/.make-sitl.lock"
flock -n 9 || { echo "make sitl: another make sitl is building in $SITL" >&2; exit 4; }
steps=()
for ap in $WANT; do
  case "$ap" in
    px4) commit="$(px4_commit)" ;;
    ardupilot) commit="$(ap_commit)" ;;
    *) echo "make sitl: unknown autopilot '$ap' (px4 ardupilot)" >&2; exit 2 ;;
  esac
  stamp="$SITL/.stamp-$ap"
  want_stamp="recipe $RECIPE_SHA commit $commit"
  if [ "${TUNNELNAV_SITL_REBUILD:-0}" != 1 ] && [ -x "${BIN[$ap]}" ]; then
    if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want_stamp" ]; then
      say "$ap is up to date (${BIN[$ap]}, ${commit:0:12})"; continue
    fi
    if [ ! -f "$stamp" ] && [ "$(git_ -C "${SRC[$ap]}" rev-parse HEAD 2>/dev/null)" = "$commit" ]; then
      echo "$want_stamp" > "$stamp"
      say "$ap: adopting the existing build at ${commit:0:12} (TUNNELNAV_SITL_REBUILD=1 rebuilds)"; continue
    fi
  fi
  steps+=("$ap")
done
scripts_stamp="$SITL/.stamp-scripts"
[ -f "$scripts_stamp" ] && [ "$(cat "$scripts_stamp")" = "$RECIPE_SHA" ] && [ -x "$SITL/run_px4_sih.sh" ] ||
  need_scripts=1
if [ ${#steps[@]} -eq 0 ] && [ -z "${need_scripts:-}" ]; then
  say "nothing to build in $SITL"; exit 0
fi

log="$SITL/make-sitl.log"
say "building ${steps[*]:-run scripts} into $SITL from $MIRROR (log $log; PX4 ~6 min, ArduCopter ~17 min on 2 cores)"
run_steps=()
[ ${#steps[@]} -gt 0 ] && run_steps=(deps venv "${steps[@]}")
run_steps+=(scripts)
if ! MIRROR="$MIRROR" SITL="$SITL" nice -n 10 bash "$RECIPE" "${run_steps[@]}" >"$log" 2>&1; then
  echo "make sitl: the build failed; the end of $log:" >&2
  tail -n 25 "$log" >&2
  exit 1
fi
for ap in "${steps[@]}"; do
  case "$ap" in px4) commit="$(px4_commit)" ;; ardupilot) commit="$(ap_commit)" ;; esac
  echo "recipe $RECIPE_SHA commit $commit" > "$SITL/.stamp-$ap"
  say "$ap built: ${BIN[$ap]}"
done
echo "$RECIPE_SHA" > "$scripts_stamp"
say "done; make test-sitl flies them (TUNNELNAV_SITL_DIR=$SITL)"
