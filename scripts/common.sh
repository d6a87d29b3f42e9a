# Shared by the example scripts: the service's address, its token and a curl that fails loudly.
# TOUCHTRACE_URL overrides the address, e.g. TOUCHTRACE_URL=http://cell-pc:8000 ./start_run.sh circle 5
# TOUCHTRACE_TOKEN: a token from `touchtrace token add` (operator to act, viewer to read), sent as
# `Authorization: Bearer ...` once the service has tokens; unset on a loopback service without tokens.
TOUCHTRACE_URL="${TOUCHTRACE_URL:-http://127.0.0.1:8000}"

# tt_curl METHOD PATH [JSON_BODY]: prints the response body; exits 1 (body on stderr) on an HTTP error.
tt_curl() {
  local method="$1" path="$2" body="${3:-}" out code
  out="$(mktemp)"
  # always JSON: the service takes actions only as application/json (a bodiless stop too), so that a
  # cross-site HTML form cannot move the arm
  local args=(-sS -o "$out" -w '%{http_code}' -X "$method" -H 'Content-Type: application/json')
  if [ -n "$body" ]; then
    args+=(--data "$body")
  fi
  # the token goes in on stdin (-H @-), not on curl's command line, so it does not show in `ps`. Only
  # then is anything piped: a curl that reads no stdin may finish before the writer runs (a loaded
  # host), and the writer's SIGPIPE failed the pipeline (pipefail) after a good reply, silently
  if [ -n "${TOUCHTRACE_TOKEN:-}" ]; then
    code="$(printf 'Authorization: Bearer %s\n' "$TOUCHTRACE_TOKEN" | curl "${args[@]}" -H @- "$TOUCHTRACE_URL$path")" \
      || { rm -f "$out"; exit 1; }
  else
    code="$(curl "${args[@]}" "$TOUCHTRACE_URL$path")" || { rm -f "$out"; exit 1; }
  fi
  if [ "$code" -ge 400 ]; then
    echo "HTTP $code from $method $path:" >&2
    cat "$out" >&2; echo >&2
    rm -f "$out"
    exit 1
  fi
  cat "$out"
  rm -f "$out"
}

# json_get KEY: read a JSON object on stdin and print one top-level field (python3 is on every lab PC
# that runs touchtrace; jq is used instead when present).
json_get() {
  if command -v jq >/dev/null 2>&1; then
    jq -rc ".$1"  # -c: an object or a list stays on one line
  else
    python3 -c 'import json, sys; v = json.load(sys.stdin)[sys.argv[1]]; print(v if not isinstance(v, (dict, list)) else json.dumps(v))' "$1"
  fi
}

# tt_save PATH OUT_FILE: GET PATH into OUT_FILE, which appears only whole: the body goes to a temporary
# file beside it and is renamed over OUT_FILE once the request succeeded, so a failure leaves nothing.
tt_save() {
  local path="$1" dest="$2" tmp
  tmp="$(mktemp "$(dirname "$dest")/.$(basename "$dest").XXXXXX")"
  if ! (tt_curl GET "$path" > "$tmp"); then rm -f "$tmp"; exit 1; fi
  mv -f "$tmp" "$dest"
}
