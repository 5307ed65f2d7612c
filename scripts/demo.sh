#!/usr/bin/env bash
# Quick start: set up if needed, start the planning node on the default robot (the bundled UR5,
# the paper's three-joint set-up), answer one planning request from the bundled client, print
# the result and where the MCAP plan log went, and stop the node.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
bash "$root/scripts/setup.sh"
export ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-$(( (RANDOM % 100) + 100 ))}
logs="$root/log/plans"
mkdir -p "$logs"
"$root/.venv/bin/riemannian_planner_node" --ros-args \
  --params-file "$root/config/planner.yaml" -p "log_dir:=$logs" > "$root/log/demo_node.log" 2>&1 &
node=$!
trap 'kill -INT $node 2>/dev/null; wait $node 2>/dev/null || true' EXIT
echo "[demo] node started (pid $node, ROS_DOMAIN_ID $ROS_DOMAIN_ID); its output: log/demo_node.log"
status=0
"$root/.venv/bin/riemannian-plan-client" "$@" || status=$?
kill -INT $node 2>/dev/null; wait $node 2>/dev/null || true
trap - EXIT
latest=$(ls -t "$logs"/*.mcap 2>/dev/null | head -n 1)
echo "[demo] MCAP plan log: ${latest:-none written}"
exit $status
