#!/usr/bin/env bash
# Localize a known part by rolling the jaw on it and wait for the answer; prints the chosen pose.
# Usage: localize.sh SHAPE|run:RUN_ID [METHOD] [APPROACH_YAW_DEG]
# e.g. ./localize.sh bean ours 30      ./localize.sh run:12      (the contour of tracking run 12)
set -euo pipefail
. "$(dirname "$0")/common.sh"
part="${1:?usage: localize.sh SHAPE|run:RUN_ID [METHOD] [APPROACH_YAW_DEG]}" method="${2:-ours}" yaw="${3:-0}"
case "$part" in
  run:*) known="\"run_id\": ${part#run:}" ;;
  *) known="\"shape\": \"$part\"" ;;
esac
loc="$(tt_curl POST /api/localizations "{$known, \"method\": \"$method\", \"approach_yaw_deg\": $yaw}" | json_get id)"
while :; do
  status="$(tt_curl GET "/api/localizations/$loc")"
  state="$(printf '%s' "$status" | json_get state)"
  echo "$(date +%T) localization $loc $state $(printf '%s' "$status" | json_get counters)" >&2
  [ "$state" = "running" ] || break
  sleep 1
done
echo "localization $loc $state: $(printf '%s' "$status" | json_get reason)" >&2
[ "$state" = "completed" ] || exit 1
printf '%s' "$status" | json_get pose
