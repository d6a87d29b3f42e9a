"""scripts/common.sh's `tt_curl` against a stand-in curl on PATH: a reply is a reply however the host
schedules the pipeline, and the token goes in on stdin, never on the command line."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

COMMON = Path(__file__).resolve().parents[3] / "scripts" / "common.sh"

# A curl that answers at once without reading its stdin, as the real one does without `-H @-`, and
# closes it: whatever a pipeline writes into it afterwards gets SIGPIPE, as on a loaded host where the
# writer was scheduled after curl had finished. With `-H @-` it reads the header from stdin, as curl does.
FAKE_CURL = """#!/usr/bin/env bash
out=""; prev=""; reads_stdin=0
for a in "$@"; do
  [ "$prev" = "-o" ] && out="$a"
  [ "$prev" = "-H" ] && [ "$a" = "@-" ] && reads_stdin=1
  prev="$a"
done
if [ "$reads_stdin" = 1 ]; then cat > "$out.header"; else exec 0<&-; fi
printf '{"ok": true}' > "$out"
printf '%s' "$*" > "$out.args"
printf 200
"""


def _tt_curl(tmp_path: Path, token: str | None) -> subprocess.CompletedProcess[str]:
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir(exist_ok=True)
    curl = bin_dir / "curl"
    curl.write_text(FAKE_CURL)
    curl.chmod(0o755)
    env = {k: v for k, v in os.environ.items() if k != "TOUCHTRACE_TOKEN"}
    env.update(PATH=f"{bin_dir}:{env['PATH']}", TMPDIR=str(tmp_path))
    if token is not None:
        env["TOUCHTRACE_TOKEN"] = token
    # the writer of any pipe into curl runs late (as a loaded host may run it): 0.2 s after curl is done
    script = f'set -euo pipefail; . "{COMMON}"; printf() {{ sleep 0.2; builtin printf "$@"; }}; tt_curl GET /api/health'
    return subprocess.run(["bash", "-c", script], env=env, capture_output=True, text=True, timeout=30, check=False)


def test_a_reply_is_not_lost_when_the_pipeline_runs_late(tmp_path: Path) -> None:
    done = _tt_curl(tmp_path, None)
    assert done.returncode == 0, done.stderr  # was 1, silently: the late printf's SIGPIPE failed the pipeline
    assert done.stdout == '{"ok": true}'


def test_the_token_goes_on_stdin_not_on_the_command_line(tmp_path: Path) -> None:
    done = _tt_curl(tmp_path, "tt_secret")
    assert done.returncode == 0, done.stderr
    assert done.stdout == '{"ok": true}'
    headers = list(tmp_path.glob("*.header"))
    args = list(tmp_path.glob("*.args"))
    assert len(headers) == 1 and headers[0].read_text() == "Authorization: Bearer tt_secret\n"
    assert len(args) == 1 and "tt_secret" not in args[0].read_text() and "-H @-" in args[0].read_text()
