# Sourced by ./tunnelnav, the Makefile and the tests: the workspace environment.
# DDS stays on loopback; ROS_DOMAIN_ID defaults to a per-shell value so that two runs on
# one machine do not see each other (set it yourself on the vehicle).
_tn_top=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
set +u
if [ -n "${TUNNELNAV_SYSTEM_ROS:-}" ]; then source /opt/ros/jazzy/setup.bash; fi
source "$_tn_top/.venv/bin/activate"
source "$_tn_top/install/setup.bash"
set -u
export ROS_AUTOMATIC_DISCOVERY_RANGE=${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}
export ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-$(( ($$ % 100) + 1 ))}
export TUNNELNAV_ROOT=$_tn_top
# Large clouds through shared memory, UDP on loopback only: see config/fastdds.xml.
export FASTRTPS_DEFAULT_PROFILES_FILE=${FASTRTPS_DEFAULT_PROFILES_FILE:-$_tn_top/config/fastdds.xml}
export MPLBACKEND=Agg
# numba's cache (tools/precompile_kernels.py fills it at set-up) is __pycache__ beside the kernels'
# sources; numba falls back to ~/.cache/numba where the checkout is read-only, and cannot import a
# kernel at all where that is not writable either: then a folder of /tmp (compiled there once).
_tn_cache=$_tn_top/src/tunnel_perception/tunnel_perception/__pycache__
[ -e "$_tn_cache" ] || _tn_cache=${_tn_cache%/__pycache__}  # numba creates it
if [ -z "${NUMBA_CACHE_DIR:-}" ] && [ ! -w "$_tn_cache" ]; then
    _tn_cache=${XDG_CACHE_HOME:-${HOME:-/nonexistent}/.cache}/numba
    if ! { mkdir -p "$_tn_cache" 2>/dev/null && [ -w "$_tn_cache" ]; }; then
        export NUMBA_CACHE_DIR=${TMPDIR:-/tmp}/tunnelnav-numba-$(id -u)
    fi
fi
unset _tn_top _tn_cache
