#!/usr/bin/env bash
# Every segment of a shape's boundary with arc length L and total curvature θ (no robot involved).
# Usage: segments.sh SHAPE LENGTH_MM TOTAL_CURVATURE_RAD      e.g. ./segments.sh cam 40 0.8
set -euo pipefail
. "$(dirname "$0")/common.sh"
shape="${1:?usage: segments.sh SHAPE LENGTH_MM TOTAL_CURVATURE_RAD}" length="${2:?length_mm}" theta="${3:?total_curvature_rad}"
tt_curl POST "/api/shapes/$shape/segments" "{\"length_mm\": $length, \"total_curvature_rad\": $theta}" | json_get segments
