#!/usr/bin/env bash
# Calibrate the jaw's wrist (seed 001 §2.2) and wait for it; prints the verification (Figure 6).
# Usage: calibrate_wrist.sh [OPTIONS_JSON]     e.g. ./calibrate_wrist.sh '{"outputs_per_point": 90}'
# On the real cell the options must say where the jaw touches the clamped part:
#   ./calibrate_wrist.sh '{"contact_mm": [400, 20], "yaw_deg": 0}'
set -euo pipefail
. "$(dirname "$0")/common.sh"
opts="${1:-}"
[ -n "$opts" ] || opts='{}'
cal="$(tt_curl POST /api/calibrations/wrist "$opts" | json_get id)"
while :; do
  status="$(tt_curl GET "/api/calibrations/wrist/$cal")"
  state="$(printf '%s' "$status" | json_get state)"
  echo "$(date +%T) wrist calibration $cal $state $(printf '%s' "$status" | json_get progress)" >&2
  [ "$state" = "running" ] || break
  sleep 1
done
[ "$state" = "completed" ] || { echo "wrist calibration $cal $state: $(printf '%s' "$status" | json_get reason)" >&2; exit 1; }
printf '%s' "$status" | json_get verification
