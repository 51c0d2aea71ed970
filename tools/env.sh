# Source this file (bash) to get the workspace's environment: the venv, ROS 2 and install/.
# tools/bootstrap.sh must have run first (the Makefile and ./magcal do that).
_magcal_root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
if [[ "${ROS_DISTRO:-}" == jazzy && -d /opt/ros/jazzy && "${MAGCAL_ROS:-}" != wheels ]]; then
  # shellcheck disable=SC1091
  . /opt/ros/jazzy/setup.bash
fi
# shellcheck disable=SC1091
. "$_magcal_root/.venv/bin/activate"
# shellcheck disable=SC1091
. "$_magcal_root/install/setup.bash"
unset _magcal_root
