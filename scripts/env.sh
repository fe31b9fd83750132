# shellcheck shell=bash
# scripts/env.sh -- source me (bash or zsh):   . scripts/env.sh
#
# Sets up the shell for this project. Two modes:
#
# venv mode (default): activates <repo>/.venv (made by scripts/bootstrap.sh),
#   whose ROS 2 Jazzy comes from the PyPI wheels (ros-jazzy-rclpy & co), and exports
#     LD_LIBRARY_PATH   += .venv/lib and .venv/lib/python3.X/site-packages/ros_*.libs
#                          (the wheels' C libraries; without them rclpy's C extension
#                          fails with "librcl_action.so: cannot open shared object file")
#     _ROS_WHEELS_BOOTSTRAP_COMPLETE=1
#                          the wheel ros-wheels-bootstrapper installs a .pth hook that
#                          re-execs EVERY python started in the venv to set LD_LIBRARY_PATH;
#                          with the path already set above, this flag skips that re-exec
#                          (saves ~30 ms per interpreter start). Unset it with LD_LIBRARY_PATH.
#     AMENT_PREFIX_PATH = .venv   ament_index_python (get_package_share_directory, ...) raises
#                          OSError without it; our ament_python packages are pip-installed
#                          into .venv, so their share/ and index markers live there
#     RMW_IMPLEMENTATION = rmw_fastrtps_cpp (if unset) -- the only RMW the wheels ship
#     ROS_DISTRO=jazzy ROS_VERSION=2 ROS_PYTHON_VERSION=3 (if unset) -- as setup.bash would
#     ROS_AUTOMATIC_DISCOVERY_RANGE = LOCALHOST (if unset) -- keep DDS discovery on this
#                          host (no multicast on the LAN); ROS_LOCALHOST_ONLY is deprecated
#                          in Jazzy. Set SUBNET yourself for multi-machine runs.
#   ROS_DOMAIN_ID is left alone: tests should pick their own to stay isolated.
#   If /opt/ros/* had been sourced and USE_SYSTEM_ROS=0 forces venv mode, the /opt/ros
#   entries are stripped from PATH, PYTHONPATH, LD_LIBRARY_PATH, AMENT_PREFIX_PATH and
#   CMAKE_PREFIX_PATH so the two installs don't mix.
#
# system mode: USE_SYSTEM_ROS=1, or USE_SYSTEM_ROS unset and a system ROS is already
#   sourced (an /opt/ros/... entry in AMENT_PREFIX_PATH). Then ROS is left alone: .venv
#   is NOT activated (its rclpy wheels would shadow /opt/ros) and no ROS variable is
#   touched; only, if ros_ws/install/local_setup.bash exists (a colcon build), it is
#   sourced as an overlay.
#
# Either way PROJECT_ROOT and PROJECT_ROS_MODE (venv|system) are exported. Sourcing it
# again is harmless (no path grows). Returns non-zero (does not exit) when .venv is missing.

if [ -n "${BASH_VERSION:-}" ]; then
    _pe_src="${BASH_SOURCE[0]}"
elif [ -n "${ZSH_VERSION:-}" ]; then
    # shellcheck disable=SC2296
    _pe_src="${(%):-%x}"
else
    _pe_src="$0"
fi
PROJECT_ROOT="$(cd "$(dirname "$_pe_src")/.." && pwd)"
export PROJECT_ROOT
unset _pe_src

# _pe_strip VAR PATTERN: drop ':'-separated entries of $VAR matching the glob PATTERN
_pe_strip() {
    [ -n "${ZSH_VERSION:-}" ] && setopt local_options glob_subst
    local _var="$1" _pat="$2" _rest _e _out=""
    eval "_rest=\"\${$_var:-}\""
    while [ -n "$_rest" ]; do
        _e="${_rest%%:*}"
        case "$_rest" in *:*) _rest="${_rest#*:}" ;; *) _rest="" ;; esac
        # shellcheck disable=SC2254
        case "$_e" in ''|$_pat) ;; *) _out="${_out:+$_out:}$_e" ;; esac
    done
    eval "$_var=\"\$_out\""
}

# _pe_libdirs VENV: print VENV/lib and the wheels' ros_*.libs dirs, ':'-joined
_pe_libdirs() {
    [ -n "${ZSH_VERSION:-}" ] && setopt local_options null_glob
    local _out="$1/lib" _d
    for _d in "$1"/lib/python3.*/site-packages/ros_*.libs; do
        [ -d "$_d" ] && _out="$_out:$_d"
    done
    printf '%s' "$_out"
}

_pe_mode="venv"
case "${USE_SYSTEM_ROS:-}" in
    1|true|yes) _pe_mode="system" ;;
    0|false|no) _pe_mode="venv" ;;
    *) case ":${AMENT_PREFIX_PATH:-}:" in *:/opt/ros/*) _pe_mode="system" ;; esac ;;
esac

if [ "$_pe_mode" = "system" ]; then
    export PROJECT_ROS_MODE=system
    if [ -z "${ROS_DISTRO:-}" ]; then
        echo "env.sh: system ROS mode but no ROS sourced; run: . /opt/ros/jazzy/setup.bash" >&2
    fi
    if [ -f "$PROJECT_ROOT/ros_ws/install/local_setup.bash" ] && [ -n "${BASH_VERSION:-}" ]; then
        # shellcheck disable=SC1091
        . "$PROJECT_ROOT/ros_ws/install/local_setup.bash"
    fi
    unset _pe_mode
    unset -f _pe_strip _pe_libdirs
    return 0 2>/dev/null || exit 0
fi
unset _pe_mode

_pe_venv="$PROJECT_ROOT/.venv"
if [ ! -x "$_pe_venv/bin/python" ]; then
    echo "env.sh: $_pe_venv missing; run scripts/bootstrap.sh first" >&2
    unset _pe_venv
    unset -f _pe_strip _pe_libdirs
    return 1 2>/dev/null || exit 1
fi

# A sourced /opt/ros must not leak into the venv setup.
for _pe_v in PATH PYTHONPATH LD_LIBRARY_PATH AMENT_PREFIX_PATH CMAKE_PREFIX_PATH; do
    _pe_strip "$_pe_v" '/opt/ros/*'
done
[ -n "${PYTHONPATH:-}" ] && export PYTHONPATH || unset PYTHONPATH
[ -n "${CMAKE_PREFIX_PATH:-}" ] && export CMAKE_PREFIX_PATH || unset CMAKE_PREFIX_PATH

# Activate (plain variables, no prompt change; 'deactivate' is not defined).
_pe_strip PATH "$_pe_venv/bin"
export PATH="$_pe_venv/bin${PATH:+:$PATH}"
export VIRTUAL_ENV="$_pe_venv"
unset PYTHONHOME

# Wheels' shared libraries (what ros_wheels_bootstrapper would compute).
_pe_ld="$(_pe_libdirs "$_pe_venv")"
_pe_strip LD_LIBRARY_PATH "$_pe_venv/*"
export LD_LIBRARY_PATH="$_pe_ld${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
export _ROS_WHEELS_BOOTSTRAP_COMPLETE=1

_pe_strip AMENT_PREFIX_PATH "$_pe_venv"
export AMENT_PREFIX_PATH="$_pe_venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"

export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"
export ROS_DISTRO="${ROS_DISTRO:-jazzy}"
export ROS_VERSION="${ROS_VERSION:-2}"
export ROS_PYTHON_VERSION="${ROS_PYTHON_VERSION:-3}"
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
export PROJECT_ROS_MODE=venv

hash -r 2>/dev/null || true
unset _pe_venv _pe_ld _pe_v
unset -f _pe_strip _pe_libdirs
return 0 2>/dev/null || true
